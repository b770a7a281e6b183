//! `photoform calibrate`: light directions from a mirror sphere (and
//! relative intensities from a matte one), written as a generic
//! `lights.txt`, with a picture of every sphere image showing the fitted
//! outline and the highlight.

use crate::output::{Kind, OutDir, OutFile};
use crate::{CalibrateArgs, Status, say};
use anyhow::{Context, Result, bail};
use ndarray::{ArrayView2, ArrayView3, Axis};
use photoform::io::{ReadOptions, find_mask, load_stack, read_mask, stack_files, write_rgb8};
use photoform::photometric::{
    Circle, Highlight, MatteShape, calibrate_mirror_sphere, matte_intensities,
};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The images of `dir` in natural order and its mask (`--mask`, else
/// `mask.png` or `<name>.mask.<ext>`).
fn sphere_stack(dir: &Path, mask: Option<&Path>, what: &str) -> Result<(Vec<String>, PathBuf)> {
    let names = stack_files(dir)?;
    let mask = match mask {
        Some(m) => m.to_path_buf(),
        None => find_mask(dir)?.with_context(|| {
            format!(
                "{}: no mask of the {what}: expected mask.png or <name>.mask.<ext> in the folder, or --mask FILE",
                dir.display()
            )
        })?,
    };
    Ok((names, mask))
}

pub(crate) fn run_calibrate(a: &CalibrateArgs, quiet: bool, force: bool) -> Result<Status> {
    let matte_shape = match a.matte_shape.as_str() {
        "sphere" => MatteShape::Sphere,
        "plane" => MatteShape::Plane,
        s => bail!("--matte-shape {s:?}: expected sphere or plane"),
    };
    if a.matte.is_none() && a.matte_mask.is_some() {
        bail!("--matte-mask needs --matte DIR");
    }
    let check_dir = a.pictures.clone().unwrap_or_else(|| {
        let stem = a
            .output
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "lights".into());
        a.output.with_file_name(format!("{stem}-calibration"))
    });
    let mut inputs: Vec<&Path> = vec![a.dir.as_path()];
    inputs.extend(a.matte.as_deref());
    inputs.extend(a.mask.as_deref());
    inputs.extend(a.matte_mask.as_deref());
    // Every output is claimed before any work.
    crate::output::refuse_same(&[("-o", &a.output), ("--pictures", &check_dir)])?;
    let mut out = OutFile::claim(&a.output, &inputs, force)?;
    let mut pics = OutDir::claim(&check_dir, &inputs, "calibrate", Kind::Result, force)?;

    let read = ReadOptions { srgb: a.srgb };
    let (names, mask_file) = sphere_stack(&a.dir, a.mask.as_deref(), "mirror sphere")?;
    let paths: Vec<PathBuf> = names.iter().map(|n| a.dir.join(n)).collect();
    let (images, _) = load_stack(&paths, &read)?;
    let mask = read_mask(&mask_file)?;
    let cal = calibrate_mirror_sphere(images.view(), mask.view())
        .with_context(|| {
            format!(
                "mirror sphere {} (mask {})",
                a.dir.display(),
                mask_file.display()
            )
        })
        .map_err(|e| rename_images(e, &names))?;

    let intensities = match &a.matte {
        Some(dir) => {
            let (mnames, mmask_file) = sphere_stack(dir, a.matte_mask.as_deref(), "matte target")?;
            if mnames.len() != names.len() {
                bail!(
                    "{}: {} images, but the mirror sphere has {}: the matte target needs one image per light, in the same order",
                    dir.display(),
                    mnames.len(),
                    names.len()
                );
            }
            let mpaths: Vec<PathBuf> = mnames.iter().map(|n| dir.join(n)).collect();
            let (mimages, _) = load_stack(&mpaths, &read)?;
            let mmask = read_mask(&mmask_file)?;
            let e = matte_intensities(mimages.view(), mmask.view(), &cal.directions, matte_shape)
                .with_context(|| format!("matte target {}", dir.display()))
                .map_err(|e| rename_images(e, &mnames))?;
            Some(e)
        }
        None => None,
    };

    // The pictures first (staged), then the lights file.
    let stage = pics.stage()?;
    for (k, name) in names.iter().enumerate() {
        let img = images.index_axis(Axis(0), k);
        let file = stage.path().join(format!("{}.png", picture_stem(name)));
        let (w, h, rgb) = picture(img, mask.view(), &cal.circle, &cal.highlights[k]);
        write_rgb8(&file, w, h, &rgb)?;
    }

    let c = cal.circle;
    let mut text = String::new();
    writeln!(
        text,
        "# photoform calibrate {}: mirror sphere {} ({} images, mask {})",
        env!("CARGO_PKG_VERSION"),
        a.dir.display(),
        names.len(),
        mask_file.display()
    )?;
    writeln!(
        text,
        "# sphere centre ({:.3}, {:.3}) px, radius {:.3} px (column, row; pixel centres at integers, row 0 at the top)",
        c.cx, c.cy, c.radius
    )?;
    writeln!(
        text,
        "# frame: x right, y up, z towards the camera; l = 2 (n.v) n - v, v = (0, 0, 1)"
    )?;
    match &a.matte {
        Some(m) => writeln!(
            text,
            "# <file> <x> <y> <z> <r> <g> <b>: relative intensities (mean 1) from the matte {} {}",
            a.matte_shape,
            m.display()
        )?,
        None => writeln!(text, "# <file> <x> <y> <z>")?,
    }
    for (k, name) in names.iter().enumerate() {
        let d = cal.directions[k];
        let hl = cal.highlights[k];
        write!(text, "{name} {:.6} {:.6} {:.6}", d[0], d[1], d[2])?;
        if let Some(e) = &intensities {
            write!(text, " {:.6} {:.6} {:.6}", e[k][0], e[k][1], e[k][2])?;
        }
        writeln!(
            text,
            "  # highlight ({:.2}, {:.2}), {} px, elevation {:.1} deg",
            hl.x,
            hl.y,
            hl.pixels,
            d[2].clamp(-1.0, 1.0).asin().to_degrees()
        )?;
    }
    // What we write must read back as a lights file.
    photoform::io::dataset::parse_lights_txt(&text, &a.output)
        .context("the calibrated lights are unusable")?;
    // Only now is anything moved into place: a failure above leaves nothing.
    pics.commit_files(stage)?;
    out.write(|tmp| std::fs::write(tmp, &text).map_err(|e| photoform::Error::io(tmp, e).into()))?;
    if quiet {
        return Ok(Status::Success);
    }
    say(&format!(
        "{}: sphere centre ({:.2}, {:.2}), radius {:.2} px; {} lights",
        a.dir.display(),
        c.cx,
        c.cy,
        c.radius,
        names.len()
    ));
    for (k, name) in names.iter().enumerate() {
        let d = cal.directions[k];
        let e = intensities
            .as_ref()
            .map(|e| format!("  intensity {:.3} {:.3} {:.3}", e[k][0], e[k][1], e[k][2]))
            .unwrap_or_default();
        say(&format!(
            "  {name:24} {:9.5} {:9.5} {:9.5}  (highlight {:.1}, {:.1}){e}",
            d[0], d[1], d[2], cal.highlights[k].x, cal.highlights[k].y
        ));
    }
    say(&format!(
        "lights -> {}; pictures -> {}",
        a.output.display(),
        check_dir.display()
    ));
    Ok(Status::Success)
}

/// Replaces "sphere image k" in an error by the file's name.
fn rename_images(e: anyhow::Error, names: &[String]) -> anyhow::Error {
    let text = format!("{e:#}");
    for (k, n) in names.iter().enumerate().rev() {
        for what in ["sphere image", "matte image"] {
            let key = format!("{what} {k}:");
            if text.contains(&key) {
                return anyhow::anyhow!(text.replace(&key, &format!("{what} {n}:")));
            }
        }
    }
    e
}

fn picture_stem(name: &str) -> String {
    Path::new(name)
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| name.to_string())
}

/// The sphere image in grey with the fitted outline (green), the mask's
/// outline (blue) and the highlight (red cross).
fn picture(
    img: ArrayView3<'_, f32>,
    mask: ArrayView2<'_, bool>,
    circle: &Circle,
    hl: &Highlight,
) -> (usize, usize, Vec<u8>) {
    let (h, w, c) = img.dim();
    let mut rgb = vec![0u8; h * w * 3];
    for r in 0..h {
        for col in 0..w {
            let g = (0..c).map(|ch| img[[r, col, ch]]).sum::<f32>() / c as f32;
            // Display gamma, so the dark sphere shows beside its highlight.
            let v = (g.clamp(0.0, 1.0).powf(1.0 / 2.2) * 255.0).round() as u8;
            rgb[(r * w + col) * 3..(r * w + col) * 3 + 3].copy_from_slice(&[v, v, v]);
        }
    }
    let mut put = |x: i64, y: i64, col: [u8; 3]| {
        if x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h {
            let i = (y as usize * w + x as usize) * 3;
            rgb[i..i + 3].copy_from_slice(&col);
        }
    };
    for r in 0..h {
        for col in 0..w {
            let edge = mask[[r, col]]
                && [(0i64, 1i64), (0, -1), (1, 0), (-1, 0)]
                    .iter()
                    .any(|(dr, dc)| {
                        let (rr, cc) = (r as i64 + dr, col as i64 + dc);
                        rr < 0
                            || cc < 0
                            || rr >= h as i64
                            || cc >= w as i64
                            || !mask[[rr as usize, cc as usize]]
                    });
            if edge {
                put(col as i64, r as i64, [60, 120, 255]);
            }
        }
    }
    let steps = (circle.radius * 8.0).ceil().max(64.0) as usize;
    for s in 0..steps {
        let t = s as f64 / steps as f64 * std::f64::consts::TAU;
        let (x, y) = (
            circle.cx + circle.radius * t.cos(),
            circle.cy + circle.radius * t.sin(),
        );
        put(x.round() as i64, y.round() as i64, [0, 220, 0]);
    }
    let (x, y) = (hl.x.round() as i64, hl.y.round() as i64);
    let arm = (circle.radius / 12.0).clamp(4.0, 20.0) as i64;
    for d in -arm..=arm {
        if d.abs() > 1 {
            put(x + d, y, [255, 0, 0]);
            put(x, y + d, [255, 0, 0]);
        }
    }
    (w, h, rgb)
}
