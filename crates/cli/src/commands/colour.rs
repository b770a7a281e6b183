//! `photoform colour convert`: colour spaces for image files, with one
//! picture per channel and a labelled contact sheet.

use crate::output::{OutDir, paths};
use crate::{ColourConvertArgs, Status, batch_files, flag, font};
use anyhow::{Result, bail};
use ndarray::{Array2, Array3, ArrayView2, Axis};
use photoform::colour::Grey;
use photoform::colour::{
    Conversion, Encoding, Image, ImageView, Order, Preset, Range, Space, Standard, convert,
    convert_back,
};
use photoform::io::write::write_rgb8;
use photoform::io::{ReadOptions, read_image, write_exr, write_png};
use std::path::Path;

/// What `--to` / `--from` name: RGB, one space, or every grey variant.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Target {
    Rgb,
    Space(Space),
    Greys,
}

/// A labelled channel picture in [0, 1].
type Tile = (String, Array2<f32>);

const GREYS: [(Grey, &str); 5] = [
    (Grey::Lightness, "grey-lightness"),
    (Grey::Average, "grey-average"),
    (Grey::Luminosity, "grey-luminosity"),
    (Grey::Bt601, "grey-bt601"),
    (Grey::Bt709, "grey-bt709"),
];

fn target(name: &str, a: &ColourConvertArgs, flag_name: &str) -> Result<Target> {
    Ok(match name.to_ascii_lowercase().as_str() {
        "rgb" => Target::Rgb,
        "greys" | "grays" | "grey-variants" | "gray-variants" => Target::Greys,
        _ => {
            let mut s: Space = name
                .parse()
                .map_err(|e: photoform::Error| flag(e, &[("space", flag_name)]))?;
            if let Space::YCbCr { standard, range } = &mut s {
                if let Some(st) = &a.standard {
                    *standard = Some(
                        st.parse::<Standard>()
                            .map_err(|e| flag(e, &[("standard", "--standard")]))?,
                    );
                }
                if let Some(r) = &a.range {
                    *range = Some(
                        r.parse::<Range>()
                            .map_err(|e| flag(e, &[("range", "--range")]))?,
                    );
                }
            }
            Target::Space(s)
        }
    })
}

pub(crate) fn run_convert(a: &ColourConvertArgs, quiet: bool, force: bool) -> Result<Status> {
    let preset: Preset = a.preset.parse()?;
    let encoding = a
        .encoding
        .as_deref()
        .map(|e| {
            e.parse::<Encoding>()
                .map_err(|e| flag(e, &[("encoding", "--encoding")]))
        })
        .transpose()?;
    let (from, to) = (target(&a.from, a, "--from")?, target(&a.to, a, "--to")?);
    let conv = |space| Conversion {
        space,
        preset,
        order: Order::Rgb,
        encoding,
    };
    let job = match (from, to) {
        (Target::Rgb, Target::Space(s)) => Job::Forward(conv(s)),
        (Target::Rgb, Target::Greys) => Job::Greys(preset),
        (Target::Space(s), Target::Rgb) => {
            if !s.invertible() {
                bail!("--from {s}: {s} has no inverse (it drops information)");
            }
            Job::Back(conv(s))
        }
        _ => bail!(
            "--from {} --to {}: one side must be rgb (convert from RGB to a space, or back)",
            a.from,
            a.to
        ),
    };
    let inputs = paths(&a.images);
    let mut out = OutDir::collection(&a.output, &inputs, "colour convert", force)?;
    batch_files(&a.images, &mut out, quiet, |path, dir, name| {
        convert_one(path, dir, name, &job, a.no_sheet)
    })
}

enum Job {
    Forward(Conversion),
    Greys(Preset),
    Back(Conversion),
}

/// Spaces whose values lie in [0, 1] for [0, 1] input (written as 16-bit PNG).
fn bounded(conv: &Conversion) -> bool {
    match conv.space {
        Space::Hsv
        | Space::Hsl
        | Space::NormalisedRgb
        | Space::LinearRgb
        | Space::Srgb
        | Space::Grey(_) => true,
        Space::YCbCr { .. } => conv.preset != Preset::Skimage,
        _ => false,
    }
}

fn as_u16(data: &Array3<f32>) -> Array3<u16> {
    data.mapv(|v| (v.clamp(0.0, 1.0) * 65535.0).round() as u16)
}

fn convert_one(path: &Path, out: &Path, name: &str, job: &Job, no_sheet: bool) -> Result<String> {
    let img = read_image(path, &ReadOptions { srgb: false })?;
    match job {
        Job::Back(conv) => return convert_back_one(path, out, name, &img.data, img.bits, conv),
        Job::Forward(_) | Job::Greys(_) => {}
    }
    if img.data.dim().2 != 3 {
        bail!("expected an RGB image, got {} channel(s)", img.data.dim().2);
    }
    let rgb = &img.data;
    let (outputs, tiles) = match job {
        Job::Forward(conv) => forward_one(out, name, rgb, conv)?,
        Job::Greys(preset) => {
            let mut written = Vec::new();
            let mut tiles = Vec::new();
            for (g, label) in GREYS {
                let conv = Conversion {
                    space: Space::Grey(g),
                    preset: *preset,
                    order: Order::Rgb,
                    encoding: None,
                };
                let Image::U16(q) = convert(ImageView::U16(as_u16(rgb).view()), &conv)? else {
                    bail!("grey conversion gave no 16-bit image");
                };
                let file = out.join(format!("{name}_{label}.png"));
                write_png(&file, q.mapv(|v| v as f32 / 65535.0).view(), 16)?;
                written.push(file);
                tiles.push((
                    label.to_string(),
                    q.index_axis(Axis(2), 0).mapv(|v| v as f32 / 65535.0),
                ));
            }
            (written, tiles)
        }
        Job::Back(_) => unreachable!("handled above"),
    };
    let mut line = format!(
        "{}: {}",
        path.display(),
        outputs
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(", ")
    );
    if !no_sheet {
        let sheet = out.join(format!(
            "{name}_{}_sheet.png",
            match job {
                Job::Forward(c) => c.space.name(),
                _ => "greys".into(),
            }
        ));
        contact_sheet(&sheet, rgb, &tiles)?;
        line += &format!(", sheet {}", sheet.display());
    }
    Ok(line)
}

/// Converts, writes the converted image and one 8-bit picture per channel;
/// returns the files and the labelled channel tiles (in [0, 1]).
fn forward_one(
    out: &Path,
    name: &str,
    rgb: &Array3<f32>,
    conv: &Conversion,
) -> Result<(Vec<std::path::PathBuf>, Vec<Tile>)> {
    let sname = conv.space.name();
    let Image::F32(f) = convert(ImageView::F32(rgb.view()), conv)? else {
        bail!("float conversion gave no float image");
    };
    let mut written = Vec::new();
    let main = if bounded(conv) {
        let file = out.join(format!("{name}_{sname}.png"));
        let data = if conv.integer_form(16) {
            match convert(ImageView::U16(as_u16(rgb).view()), conv)? {
                Image::U16(q) => q.mapv(|v| v as f32 / 65535.0),
                _ => bail!("16-bit conversion gave no 16-bit image"),
            }
        } else {
            f.clone()
        };
        write_png(&file, data.view(), 16)?;
        file
    } else {
        let file = out.join(format!("{name}_{sname}.exr"));
        write_exr(&file, f.view(), "Y")?;
        file
    };
    written.push(main);
    let names = conv.channel_names();
    let mut tiles = Vec::new();
    for (c, ch) in names.iter().enumerate() {
        let plane = f.index_axis(Axis(2), c);
        let (view, label) = viewable(plane, ch, conv);
        let file = out.join(format!("{name}_{sname}_{ch}.png"));
        write_png(&file, view.clone().insert_axis(Axis(2)).view(), 8)?;
        written.push(file);
        tiles.push((label, view));
    }
    Ok((written, tiles))
}

/// A channel scaled to [0, 1] for viewing, and its label with the range shown.
fn viewable(plane: ArrayView2<'_, f32>, ch: &str, conv: &Conversion) -> (Array2<f32>, String) {
    let hue = ch == "H" && matches!(conv.space, Space::Hsv | Space::Hsl);
    if hue && conv.preset != Preset::Skimage {
        return (plane.mapv(|v| v / 360.0), format!("{ch} 0-360"));
    }
    if bounded(conv) {
        return (plane.to_owned(), format!("{ch} 0-1"));
    }
    let (lo, hi) = plane
        .iter()
        .filter(|v| v.is_finite())
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    let span = hi - lo;
    let view = if span > 0.0 && span.is_finite() {
        plane.mapv(|v| (v - lo) / span)
    } else {
        Array2::from_elem(plane.dim(), 0.5)
    };
    (view, format!("{ch} {} TO {}", short(lo), short(hi)))
}

fn short(v: f32) -> String {
    if !v.is_finite() {
        "NONE".into()
    } else if v.abs() >= 100.0 {
        format!("{v:.0}")
    } else {
        format!("{v:.2}")
    }
}

fn convert_back_one(
    path: &Path,
    out: &Path,
    name: &str,
    data: &Array3<f32>,
    bits: u8,
    conv: &Conversion,
) -> Result<String> {
    if data.dim().2 != 3 {
        bail!(
            "expected a 3-channel {} image, got {} channel(s)",
            conv.space,
            data.dim().2
        );
    }
    // Integer files hold the integer representation `convert` writes, or
    // (a bounded space without one) its float form in [0, 1], which the
    // inverse reads as `v / top`.
    let integer = conv.integer_form(bits) || bounded(conv);
    let back = match bits {
        8 if integer => convert_back(
            ImageView::U8(data.mapv(|v| (v * 255.0).round() as u8).view()),
            conv,
        )?,
        16 if integer => convert_back(ImageView::U16(as_u16(data).view()), conv)?,
        8 | 16 => bail!(
            "{}-bit file, but {} with the {} preset has no integer form (its values leave [0, 1]); expected an EXR (float) file",
            bits,
            conv.space,
            conv.preset
        ),
        _ => convert_back(ImageView::F32(data.view()), conv)?,
    };
    let file = match back {
        Image::U8(a) => {
            let f = out.join(format!("{name}_rgb.png"));
            write_png(&f, a.mapv(|v| v as f32 / 255.0).view(), 8)?;
            f
        }
        Image::U16(a) => {
            let f = out.join(format!("{name}_rgb.png"));
            write_png(&f, a.mapv(|v| v as f32 / 65535.0).view(), 16)?;
            f
        }
        Image::F32(a) => {
            let f = out.join(format!("{name}_rgb.exr"));
            write_exr(&f, a.view(), "Y")?;
            f
        }
    };
    Ok(format!(
        "{}: {} -> rgb {}",
        path.display(),
        conv.space,
        file.display()
    ))
}

const TILE_H: usize = 256;
/// Label size on the contact sheet, pixels.
const LABEL_PX: f32 = 16.0;
const PAD: usize = 8;

/// Box-filters a plane (or each channel) to height `TILE_H` at most.
fn shrink(img: &Array3<f32>) -> Array3<f32> {
    let (h, w, c) = img.dim();
    let f = h.div_ceil(TILE_H).max(1);
    if f == 1 {
        return img.clone();
    }
    let (nh, nw) = (h / f, (w / f).max(1));
    Array3::from_shape_fn((nh.max(1), nw, c), |(r, x, k)| {
        let mut s = 0.0;
        let mut n = 0.0;
        for dy in 0..f {
            for dx in 0..f {
                let (y, xx) = (r * f + dy, x * f + dx);
                if y < h && xx < w {
                    s += img[[y, xx, k]];
                    n += 1.0;
                }
            }
        }
        if n > 0.0 { s / n } else { 0.0 }
    })
}

/// Writes the original and every labelled tile in one row, labels above.
fn contact_sheet(path: &Path, rgb: &Array3<f32>, tiles: &[Tile]) -> Result<()> {
    let mut all = vec![("original".to_string(), shrink(rgb))];
    for (label, t) in tiles {
        let t3 = t.view().insert_axis(Axis(2));
        let t3 = ndarray::concatenate(Axis(2), &[t3, t3, t3])?;
        all.push((label.clone(), shrink(&t3)));
    }
    let label_h = font::line_height(LABEL_PX) + 2 * PAD;
    let th = all.iter().map(|(_, t)| t.dim().0).max().unwrap_or(1);
    let widths: Vec<usize> = all
        .iter()
        .map(|(l, t)| t.dim().1.max(font::text_width(l, LABEL_PX)))
        .collect();
    let w = widths.iter().sum::<usize>() + PAD * (all.len() + 1);
    let h = label_h + th + PAD;
    let mut buf = vec![255u8; w * h * 3];
    let mut x0 = PAD;
    for ((label, t), tw) in all.iter().zip(&widths) {
        font::draw(&mut buf, w, x0, PAD, label, LABEL_PX, [0, 0, 0]);
        let (rh, rw, _) = t.dim();
        for r in 0..rh {
            for c in 0..rw {
                let o = ((label_h + r) * w + x0 + c) * 3;
                for k in 0..3 {
                    let v = t[[r, c, k]];
                    buf[o + k] = if v.is_finite() {
                        (v.clamp(0.0, 1.0) * 255.0).round() as u8
                    } else {
                        0
                    };
                }
            }
        }
        x0 += tw + PAD;
    }
    write_rgb8(path, w, h, &buf)?;
    Ok(())
}
