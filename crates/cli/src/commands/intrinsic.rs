//! `photoform intrinsic compose | recolour | decompose`.

use crate::output::{OutDir, OutFile, paths, stem, unique_names};
use crate::{
    IntrinsicComposeArgs, IntrinsicDecomposeArgs, IntrinsicRecolourArgs, Status, batch_files, flag,
    say,
};
use anyhow::{Context, Result, bail};
use ndarray::{Array3, ArrayView3, Axis, concatenate};
use photoform::intrinsic::{
    DecompositionMethod, RetinexOptions, compose, difference, from_photometric_stereo, recolour,
    retinex, weiss,
};
use photoform::io::{
    LoadOptions, ReadOptions, load_dataset, read_image, read_mask, write_exr, write_png,
};
use photoform::photometric::{Method, SolveOptions};
use std::path::{Path, PathBuf};

fn read(path: &Path) -> Result<(Array3<f32>, u8)> {
    let img = read_image(path, &ReadOptions { srgb: false })?;
    Ok((img.data, img.bits))
}

/// Writes `data` at `bits` (8/16: PNG, clipped; 32: EXR).
fn write(path: &Path, data: ArrayView3<'_, f32>, bits: u8) -> Result<()> {
    match bits {
        8 | 16 => write_png(path, data, bits)?,
        _ => write_exr(path, data, "Y")?,
    }
    Ok(())
}

pub(crate) fn run_compose(a: &IntrinsicComposeArgs, force: bool) -> Result<Status> {
    let mut inputs = vec![a.albedo.as_path(), a.shading.as_path()];
    inputs.extend(a.original.as_deref());
    let ext = a
        .output
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase());
    let exr = match ext.as_deref() {
        Some("exr") => true,
        Some("png") => false,
        _ => bail!(
            "{}: expected a .png (8 or 16 bits) or .exr (float) file name",
            a.output.display()
        ),
    };
    // The bits asked for are checked before any work; the inputs' after reading them.
    let check_bits = |bits: u8| -> Result<()> {
        if ![8, 16, 32].contains(&bits) {
            bail!("--bits {bits}: expected 8, 16 or 32 (float EXR)");
        }
        if bits == 32 && !exr {
            bail!(
                "{}: float output is written as EXR; name the file .exr or pick --bits 8/16",
                a.output.display()
            );
        }
        Ok(())
    };
    if let Some(b) = a.bits {
        check_bits(b)?;
    }
    let mut out = OutFile::claim(&a.output, &inputs, force)?;
    let (albedo, ab) = read(&a.albedo)?;
    let (shading, sb) = read(&a.shading)?;
    let image = compose(albedo.view(), shading.view())
        .with_context(|| format!("{} x {}", a.albedo.display(), a.shading.display()))?;
    let bits = a
        .bits
        .unwrap_or(if ab == 32 || sb == 32 { 32 } else { ab.max(sb) });
    check_bits(bits)?;
    let bits = if exr { 32 } else { bits };
    if let Some(orig) = &a.original {
        let (o, _) = read(orig)?;
        let d = difference(image.view(), o.view()).with_context(|| orig.display().to_string())?;
        say(&format!(
            "composition (float) vs {}: mean abs error {:.3e}, max {:.3e} ([0, 1] units)",
            orig.display(),
            d.mean,
            d.max
        ));
        if bits != 32 {
            let top = if bits == 8 { 255.0 } else { 65535.0 };
            let q = image.mapv(|v| (v.clamp(0.0, 1.0) * top).round() / top);
            let d = difference(q.view(), o.view())?;
            say(&format!(
                "as written ({bits}-bit): mean abs error {:.3e}, max {:.3e}",
                d.mean, d.max
            ));
        }
    }
    out.write(|tmp| write(tmp, image.view(), bits))?;
    say(&format!("wrote {} ({} bits)", a.output.display(), bits));
    Ok(Status::Success)
}

/// `R,G,B` in 0..255 units.
fn parse_colour(s: &str) -> Result<[f32; 3]> {
    let v: Vec<f32> = s
        .split(',')
        .map(|t| t.trim().parse::<f32>())
        .collect::<std::result::Result<_, _>>()
        .with_context(|| format!("--colour {s:?}: expected R,G,B in 0..255"))?;
    if v.len() != 3 || v.iter().any(|x| !(0.0..=255.0).contains(x)) {
        bail!("--colour {s:?}: expected three values R,G,B in 0..255");
    }
    Ok([v[0] / 255.0, v[1] / 255.0, v[2] / 255.0])
}

pub(crate) fn run_recolour(a: &IntrinsicRecolourArgs, force: bool) -> Result<Status> {
    let colour = parse_colour(&a.colour)?;
    let mut inputs = vec![a.albedo.as_path(), a.shading.as_path()];
    inputs.extend(a.mask.as_deref());
    let mut out = OutDir::collection(&a.output, &inputs, "intrinsic recolour", force)?;
    let (albedo, bits) = read(&a.albedo)?;
    let (shading, _) = read(&a.shading)?;
    let mask = a.mask.as_ref().map(|m| read_mask(m)).transpose()?;
    let (new_albedo, old) = recolour(albedo.view(), mask.as_ref().map(|m| m.view()), colour)
        .with_context(|| a.albedo.display().to_string())?;
    let before = compose(albedo.view(), shading.view())?;
    let after = compose(new_albedo.view(), shading.view())?;
    let stage = out.stage()?;
    let dir = stage.path();
    let bits = if bits == 16 { 16 } else { 8 };
    write_png(&dir.join("albedo_recoloured.png"), new_albedo.view(), bits)?;
    write_png(&dir.join("recoloured.png"), after.view(), bits)?;
    // Side by side, each scaled by the same factor so the darker composition is visible.
    let top = before
        .iter()
        .chain(after.iter())
        .fold(0.0f32, |m, &v| m.max(v));
    let k = if top > 0.0 { 1.0 / top } else { 1.0 };
    let (h, _, _) = before.dim();
    let gap = Array3::<f32>::ones((h, 8, 3));
    let pair = concatenate(
        Axis(1),
        &[
            before.mapv(|v| v * k).view(),
            gap.view(),
            after.mapv(|v| v * k).view(),
        ],
    )?;
    write_png(&dir.join("side_by_side.png"), pair.view(), 8)?;
    out.commit_files(stage)?;
    let side = a.output.join("side_by_side.png");
    say(&format!(
        "{}: material colour {:.1} {:.1} {:.1} (0-255) -> {:.1} {:.1} {:.1}; wrote {}, {}",
        a.albedo.display(),
        old[0] * 255.0,
        old[1] * 255.0,
        old[2] * 255.0,
        colour[0] * 255.0,
        colour[1] * 255.0,
        colour[2] * 255.0,
        a.output.join("recoloured.png").display(),
        side.display()
    ));
    Ok(Status::Success)
}

fn write_pair(
    out: &Path,
    name: &str,
    albedo: &Array3<f32>,
    shading: ndarray::ArrayView2<'_, f32>,
) -> Result<()> {
    write_exr(&out.join(format!("{name}_albedo.exr")), albedo.view(), "Y")?;
    let top = albedo
        .iter()
        .fold(0.0f32, |m, &v| if v.is_finite() { m.max(v) } else { m });
    let k = if top > 0.0 { 1.0 / top } else { 1.0 };
    write_png(
        &out.join(format!("{name}_albedo.png")),
        albedo.mapv(|v| v * k).view(),
        16,
    )?;
    write_png(
        &out.join(format!("{name}_shading.png")),
        shading.insert_axis(Axis(2)),
        16,
    )?;
    Ok(())
}

pub(crate) fn run_decompose(
    a: &IntrinsicDecomposeArgs,
    quiet: bool,
    force: bool,
) -> Result<Status> {
    let mut inputs = paths(&a.inputs);
    inputs.extend(a.mask.as_deref());
    let mut out = OutDir::collection(&a.output, &inputs, "intrinsic decompose", force)?;
    let mask = a.mask.as_ref().map(|m| read_mask(m)).transpose()?;
    let mv = mask.as_ref().map(|m| m.view());
    let method: DecompositionMethod = a
        .method
        .parse()
        .map_err(|e| flag(e, &[("method", "--method")]))?;
    match method {
        DecompositionMethod::Retinex => {
            let opts = RetinexOptions {
                grey_threshold: a.grey_threshold,
                chroma_threshold: a.chroma_threshold,
                log_floor: a.log_floor,
            };
            batch_files(&a.inputs, &mut out, quiet, |path, dir, name| {
                let (img, _) = read(path)?;
                let d = retinex(img.view(), mv, &opts)?;
                let s = d.shading.into_dimensionality::<ndarray::Ix2>()?;
                write_pair(dir, name, &d.albedo, s.view())?;
                Ok(format!(
                    "{}: retinex -> {name}_albedo.exr/.png, {name}_shading.png ({} samples raised to the log floor)",
                    path.display(),
                    d.clamped
                ))
            })
        }
        DecompositionMethod::Weiss => {
            if a.inputs.len() < 2 {
                bail!(
                    "weiss needs at least 2 images of the scene (got {})",
                    a.inputs.len()
                );
            }
            let mut imgs = Vec::new();
            for p in &a.inputs {
                let (img, _) = read(p)?;
                if let Some(first) = imgs.first().map(|f: &Array3<f32>| f.dim())
                    && first != img.dim()
                {
                    bail!(
                        "{}: {:?}, expected {:?} like the first image",
                        p.display(),
                        img.dim(),
                        first
                    );
                }
                imgs.push(img);
            }
            let views: Vec<_> = imgs.iter().map(|i| i.view()).collect();
            let stack = ndarray::stack(Axis(0), &views)?;
            let d = weiss(stack.view(), mv, a.log_floor)?;
            stack_outputs(&mut out, "weiss", &unique_names(&a.inputs, stem), &d)
        }
        DecompositionMethod::PhotometricStereo => {
            let [dir] = a.inputs.as_slice() else {
                bail!(
                    "ps takes one dataset folder (got {} inputs)",
                    a.inputs.len()
                );
            };
            let ds = load_dataset(dir, &LoadOptions::default())?;
            let m = mask.as_ref().or(ds.mask.as_ref()).map(|m| m.view());
            let opts = SolveOptions {
                method: Method::Threshold,
                ..Default::default()
            };
            let images = ds.images.to_array()?;
            let d = from_photometric_stereo(images.view(), &ds.lights, m, &opts)?;
            let files: Vec<PathBuf> = ds.names.iter().map(PathBuf::from).collect();
            stack_outputs(&mut out, "ps", &unique_names(&files, stem), &d)
        }
    }
}

fn stack_outputs(
    out: &mut OutDir,
    method: &str,
    names: &[String],
    d: &photoform::intrinsic::Decomposition,
) -> Result<Status> {
    let stage = out.stage()?;
    let dir = stage.path();
    let sh = d.shading.view().into_dimensionality::<ndarray::Ix3>()?;
    write_exr(&dir.join("albedo.exr"), d.albedo.view(), "Y")?;
    let top = d.albedo.iter().fold(0.0f32, |m, &v| m.max(v));
    let k = if top > 0.0 { 1.0 / top } else { 1.0 };
    write_png(&dir.join("albedo.png"), d.albedo.mapv(|v| v * k).view(), 16)?;
    let stop = sh.iter().fold(0.0f32, |m, &v| m.max(v));
    let ks = if stop > 0.0 { 1.0 / stop } else { 1.0 };
    for (i, name) in names.iter().enumerate() {
        write_png(
            &dir.join(format!("{name}_shading.png")),
            sh.index_axis(Axis(0), i)
                .mapv(|v| v * ks)
                .insert_axis(Axis(2))
                .view(),
            16,
        )?;
    }
    out.commit_files(stage)?;
    say(&format!(
        "{method}: {} images -> {} (albedo.exr/.png, <name>_shading.png)",
        names.len(),
        out.path().display()
    ));
    Ok(Status::Success)
}
