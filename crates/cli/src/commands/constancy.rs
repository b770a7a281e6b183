//! `photoform constancy correct | evaluate`.

use crate::output::{OutDir, OutFile, paths};
use crate::{
    ConstancyCorrectArgs, ConstancyEvaluateArgs, ConstancyMethodArgs, Status, batch_files, flag,
    say,
};
use anyhow::{Result, bail};
use ndarray::{Array3, Axis, concatenate};
use photoform::constancy::{
    Correction, EstimateOptions, Method, apply_gains, estimate, evaluate, gains, load_constancy_set,
};
use photoform::io::{ReadOptions, linear_to_srgb, read_image, write_exr, write_png};
use std::path::Path;

fn methods(a: &ConstancyMethodArgs, allow_all: bool) -> Result<Vec<Method>> {
    if a.method == "all" {
        if !allow_all {
            bail!("--method all is only for evaluate; pick one method to correct with");
        }
        return Ok(Method::all());
    }
    let m = Method::from_parts(&a.method, a.p, a.sigma, a.percentile).map_err(|e| {
        flag(
            e,
            &[
                ("p", "--p"),
                ("sigma", "--sigma"),
                ("percentile", "--percentile"),
                ("method", "--method"),
            ],
        )
    })?;
    Ok(vec![m])
}

fn estimate_options(a: &ConstancyMethodArgs) -> Result<EstimateOptions> {
    let opts = EstimateOptions {
        saturation: a.saturation,
        black: a.black,
    };
    opts.check()
        .map_err(|e| flag(e, &[("saturation", "--saturation"), ("black", "--black")]))?;
    Ok(opts)
}

pub(crate) fn run_correct(a: &ConstancyCorrectArgs, quiet: bool, force: bool) -> Result<Status> {
    let method = methods(&a.method, false)?.remove(0);
    let opts = estimate_options(&a.method)?;
    let form: Correction = a.form.parse()?;
    let inputs = paths(&a.images);
    let mut out = OutDir::collection(&a.output, &inputs, "constancy correct", force)?;
    let job = Job {
        method,
        opts,
        form,
        clip: a.clip,
        srgb: a.method.srgb,
    };
    batch_files(&a.images, &mut out, quiet, |path, dir, stem| {
        correct_one(path, dir, stem, &job)
    })
}

/// What `correct` does to each image.
struct Job {
    method: Method,
    opts: EstimateOptions,
    form: Correction,
    clip: bool,
    srgb: bool,
}

/// Corrects `path`, writing into `dir` under the output name `stem`.
fn correct_one(path: &Path, dir: &Path, stem: &str, job: &Job) -> Result<String> {
    let Job {
        method,
        opts,
        form,
        clip,
        srgb,
    } = job;
    let (clip, srgb) = (*clip, *srgb);
    let img = read_image(path, &ReadOptions { srgb })?;
    if img.data.dim().2 != 3 {
        bail!("expected an RGB image, got {} channel(s)", img.data.dim().2);
    }
    let e = estimate(img.data.view(), method, opts)?;
    let g = gains(img.data.view(), e, form)?;
    let corrected = apply_gains(img.data.view(), g, clip);
    write_exr(
        &dir.join(format!("{stem}_corrected.exr")),
        corrected.view(),
        "Y",
    )?;
    let view = |a: &Array3<f32>| -> Array3<f32> {
        a.mapv(|v| {
            let v = v.clamp(0.0, 1.0);
            if srgb { linear_to_srgb(v) } else { v }
        })
    };
    let bits = if img.bits == 16 { 16 } else { 8 };
    write_png(
        &dir.join(format!("{stem}_corrected.png")),
        view(&corrected).view(),
        bits,
    )?;
    let (h, _, _) = img.data.dim();
    let gap = Array3::<f32>::ones((h, 8, 3));
    let pair = concatenate(
        Axis(1),
        &[view(&img.data).view(), gap.view(), view(&corrected).view()],
    )?;
    write_png(
        &dir.join(format!("{stem}_before_after.png")),
        pair.view(),
        8,
    )?;
    let means: Vec<String> = (0..3)
        .map(|c| {
            format!(
                "{:.2}",
                corrected.index_axis(Axis(2), c).mean().unwrap_or(0.0) * 255.0
            )
        })
        .collect();
    Ok(format!(
        "{}: illuminant {:.4} {:.4} {:.4} ({}), gains {:.4} {:.4} {:.4}, corrected channel means x255 {} -> {}",
        path.display(),
        e[0],
        e[1],
        e[2],
        method.label(),
        g[0],
        g[1],
        g[2],
        means.join(" "),
        dir.join(format!("{stem}_corrected.png")).display()
    ))
}

pub(crate) fn run_evaluate(a: &ConstancyEvaluateArgs, force: bool) -> Result<Status> {
    let ms = methods(&a.method, true)?;
    let opts = estimate_options(&a.method)?;
    let mut json_out = a
        .json
        .as_deref()
        .map(|p| OutFile::claim(p, &[a.dataset.as_path()], force))
        .transpose()?;
    let set = load_constancy_set(&a.dataset)?;
    let results = evaluate(&set, &ms, &opts, a.method.srgb)?;
    say(&format!(
        "{} ({} layout, {} images): recovery angular error in degrees",
        a.dataset.display(),
        set.layout,
        set.items.len()
    ));
    say(&format!(
        "{:44} {:>7} {:>7} {:>8} {:>7} {:>8} {:>7}",
        "method", "mean", "median", "trimean", "best25", "worst25", "max"
    ));
    for r in &results {
        let s = r.stats;
        say(&format!(
            "{:44} {:7.3} {:7.3} {:8.3} {:7.3} {:8.3} {:7.3}",
            r.method, s.mean, s.median, s.trimean, s.best25, s.worst25, s.max
        ));
    }
    if let Some(file) = &mut json_out {
        let json = serde_json::json!({
            "dataset": a.dataset.display().to_string(),
            "layout": set.layout,
            "images": set.items.len(),
            "saturation": opts.saturation,
            "black": opts.black,
            "methods": results,
        });
        file.write(|tmp| {
            std::fs::write(tmp, serde_json::to_string_pretty(&json)? + "\n")
                .map_err(|e| photoform::Error::io(tmp, e).into())
        })?;
    }
    Ok(Status::Success)
}
