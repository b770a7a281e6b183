//! `photoform constancy estimate | correct | evaluate | train`.

use crate::output::{OutDir, OutFile, paths};
use crate::{
    ConstancyCorrectArgs, ConstancyEstimateArgs, ConstancyEvaluateArgs, ConstancyMethodArgs,
    ConstancyTrainArgs, Status, batch_files, flag, say,
};
use anyhow::{Context, Result, bail};
use ndarray::{Array3, Axis, concatenate};
use photoform::constancy::ffcc::{self, Sample, TrainOptions};
use photoform::constancy::{
    ConstancySet, Correction, EstimateOptions, Estimator, Method, apply_gains, evaluate, gains,
    load_constancy_set, read_item, read_rgb, recovery_error, recovery_stats,
};
use photoform::io::{ReadOptions, linear_to_srgb, read_image, write_exr, write_png};
use std::path::Path;

/// The estimators `--method` names: one, or (`many`) a comma-separated
/// list and `all` (every learning-free method).
fn methods(a: &ConstancyMethodArgs, many: bool) -> Result<Vec<Estimator>> {
    let names: Vec<&str> = a
        .method
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .collect();
    if names.len() != 1 && !many {
        bail!("--method {:?}: pick one method to correct with", a.method);
    }
    if a.model.is_some() && !names.iter().any(|n| n.eq_ignore_ascii_case("ffcc")) {
        bail!(
            "--model is the model of --method ffcc; --method is {:?}",
            a.method
        );
    }
    let mut out = Vec::new();
    for name in names {
        if name == "all" {
            if !many {
                bail!("--method all is for evaluate and estimate; pick one method to correct with");
            }
            out.extend(Method::all().into_iter().map(Estimator::from));
            continue;
        }
        if name.eq_ignore_ascii_case("ffcc") {
            out.push(match &a.model {
                Some(p) => Estimator::ffcc_file(p)?,
                None => Estimator::ffcc_builtin()?,
            });
            continue;
        }
        let m = Method::from_parts(name, a.p, a.sigma, a.percentile).map_err(|e| {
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
        out.push(m.into());
    }
    if out.is_empty() {
        bail!("--method is empty");
    }
    Ok(out)
}

fn estimate_options(a: &ConstancyMethodArgs) -> Result<EstimateOptions> {
    let opts = EstimateOptions {
        saturation: a.pixels.saturation,
        black: a.pixels.black,
    };
    opts.check()
        .map_err(|e| flag(e, &[("saturation", "--saturation"), ("black", "--black")]))?;
    Ok(opts)
}

pub(crate) fn run_correct(a: &ConstancyCorrectArgs, quiet: bool, force: bool) -> Result<Status> {
    let method = methods(&a.method, false)?.remove(0);
    let opts = estimate_options(&a.method)?;
    let form: Correction = a.form.parse()?;
    let mut inputs = paths(&a.images);
    inputs.extend(a.method.model.as_deref());
    let mut out = OutDir::collection(&a.output, &inputs, "constancy correct", force)?;
    let job = Job {
        method,
        opts,
        form,
        clip: a.clip,
        srgb: a.method.pixels.srgb,
    };
    batch_files(&a.images, &mut out, quiet, |path, dir, stem| {
        correct_one(path, dir, stem, &job)
    })
}

/// What `correct` does to each image.
struct Job {
    method: Estimator,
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
    let e = method.estimate(img.data.view(), opts)?;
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
    let mut inputs: Vec<&Path> = a.datasets.iter().map(|p| p.as_path()).collect();
    inputs.extend(a.method.model.as_deref());
    let mut json_out = a
        .json
        .as_deref()
        .map(|p| OutFile::claim(p, &inputs, force))
        .transpose()?;
    let (set, _) = load_sets(&a.datasets)?;
    let results = evaluate(&set, &ms, &opts, a.method.pixels.srgb)?;
    say(&format!(
        "{} ({} layout, {} images): recovery angular error in degrees",
        set.path.display(),
        set.layout,
        set.items.len()
    ));
    say(&format!(
        "{:44} {:>7} {:>7} {:>8} {:>7} {:>8} {:>7}",
        "method", "mean", "median", "trimean", "best25", "worst25", "max"
    ));
    let mut failed = 0usize;
    for r in &results {
        let s = r.stats;
        say(&format!(
            "{:44} {:7.3} {:7.3} {:8.3} {:7.3} {:8.3} {:7.3}",
            r.method, s.mean, s.median, s.trimean, s.best25, s.worst25, s.max
        ));
        for (name, why) in &r.failures {
            eprintln!("photoform: error: {name}: {}: {why}", r.method);
        }
        failed += r.failures.len();
        if !r.failures.is_empty() {
            say(&format!(
                "  ({} of {} images: {} could not be estimated, listed above)",
                s.count,
                set.items.len(),
                r.failures.len()
            ));
        }
    }
    if let Some(file) = &mut json_out {
        let json = serde_json::json!({
            "dataset": set.path.display().to_string(),
            "datasets": a.datasets.iter().map(|d| d.display().to_string()).collect::<Vec<_>>(),
            "layout": set.layout,
            "images": set.items.len(),
            "saturation": opts.saturation,
            "black": opts.black,
            "methods": results,
        });
        file.write_json(&json)?;
    }
    Ok(if failed > 0 {
        Status::PartialFailure
    } else {
        Status::Success
    })
}

/// Several datasets as one set (item names prefixed by their folder's
/// name when there are several) and each item's dataset index.
fn load_sets(dirs: &[std::path::PathBuf]) -> Result<(ConstancySet, Vec<usize>)> {
    let mut sets = Vec::new();
    for d in dirs {
        sets.push(load_constancy_set(d)?);
    }
    if sets.len() == 1 {
        let s = sets.remove(0);
        let groups = vec![0; s.items.len()];
        return Ok((s, groups));
    }
    let layout = if sets.iter().all(|s| s.layout == sets[0].layout) {
        sets[0].layout
    } else {
        "mixed"
    };
    let mut items = Vec::new();
    let mut groups = Vec::new();
    let mut names = Vec::new();
    for (g, s) in sets.into_iter().enumerate() {
        let folder = s
            .path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        names.push(s.path.display().to_string());
        for mut it in s.items {
            it.name = format!("{folder}/{}", it.name);
            items.push(it);
            groups.push(g);
        }
    }
    Ok((
        ConstancySet {
            path: std::path::PathBuf::from(names.join(" + ")),
            layout,
            items,
        },
        groups,
    ))
}

pub(crate) fn run_estimate(a: &ConstancyEstimateArgs, force: bool) -> Result<Status> {
    let ms = methods(&a.method, true)?;
    let opts = estimate_options(&a.method)?;
    let mut inputs: Vec<&Path> = a.images.iter().map(|p| p.as_path()).collect();
    inputs.extend(a.method.model.as_deref());
    let mut json_out = a
        .json
        .as_deref()
        .map(|p| OutFile::claim(p, &inputs, force))
        .transpose()?;
    let mut rows = Vec::new();
    let mut failed = 0usize;
    for path in &a.images {
        let img = match read_rgb(path, a.method.pixels.srgb) {
            Ok(i) => i,
            Err(e) => {
                eprintln!("photoform: error: {e:#}");
                // One failure record per method asked for, as when a method
                // fails: every (image, method) pair has its row.
                for m in &ms {
                    failed += 1;
                    rows.push(serde_json::json!({
                        "image": path.display().to_string(),
                        "method": m.label(),
                        "error": format!("{e:#}"),
                    }));
                }
                continue;
            }
        };
        for m in &ms {
            let (rgb, extra) = match m {
                Estimator::Ffcc { model, .. } => match model.estimate(img.view(), &opts) {
                    Ok(e) => (Ok(e.rgb), Some(e)),
                    Err(e) => (Err(e), None),
                },
                _ => (m.estimate(img.view(), &opts), None),
            };
            match rgb {
                Ok(e) => {
                    let unc = extra
                        .map(|x| format!(", uncertainty {:.2} deg", x.uncertainty))
                        .unwrap_or_default();
                    say(&format!(
                        "{}: {} illuminant {:.4} {:.4} {:.4}{unc}",
                        path.display(),
                        m.label(),
                        e[0],
                        e[1],
                        e[2]
                    ));
                    let mut row = serde_json::json!({
                        "image": path.display().to_string(),
                        "method": m.label(),
                        "illuminant": e,
                    });
                    if let Some(x) = extra {
                        row["uncertainty"] = serde_json::json!(x.uncertainty);
                        row["covariance"] = serde_json::json!(x.covariance);
                        row["log_chroma"] = serde_json::json!(x.uv);
                    }
                    rows.push(row);
                }
                Err(e) => {
                    eprintln!("photoform: error: {}: {}: {e}", path.display(), m.label());
                    failed += 1;
                    rows.push(serde_json::json!({
                        "image": path.display().to_string(),
                        "method": m.label(),
                        "error": e.to_string(),
                    }));
                }
            }
        }
    }
    if let Some(file) = &mut json_out {
        let json = serde_json::json!({
            "saturation": opts.saturation,
            "black": opts.black,
            "estimates": rows,
        });
        file.write_json(&json)?;
    }
    Ok(if failed == 0 {
        Status::Success
    } else {
        Status::PartialFailure
    })
}

fn train_options(a: &ConstancyTrainArgs) -> Result<TrainOptions> {
    let d = TrainOptions::default();
    let o = TrainOptions {
        bins: a.bins,
        bin_size: a.bin_size,
        filter_tv: a.filter_tv.unwrap_or(d.filter_tv),
        filter_l2: a.filter_l2.unwrap_or(d.filter_l2),
        bias_tv: a.bias_tv.unwrap_or(d.bias_tv),
        bias_l2: a.bias_l2.unwrap_or(d.bias_l2),
        convex_iterations: a.convex_iterations.unwrap_or(d.convex_iterations),
        iterations: a.iterations.unwrap_or(d.iterations),
        gain_tv: a.gain_tv.unwrap_or(d.gain_tv),
        gain_l2: a.gain_l2.unwrap_or(d.gain_l2),
        gain_iterations: a.gain_iterations.unwrap_or(d.gain_iterations),
        working_size: a.working_size.unwrap_or(d.working_size),
        saturation: a.pixels.saturation,
        black: a.pixels.black,
    };
    o.check().map_err(|e| {
        flag(
            e,
            &[
                ("bins", "--bins"),
                ("bin_size", "--bin-size"),
                ("filter_tv", "--filter-tv"),
                ("filter_l2", "--filter-l2"),
                ("bias_tv", "--bias-tv"),
                ("bias_l2", "--bias-l2"),
                ("gain_tv", "--gain-tv"),
                ("gain_l2", "--gain-l2"),
                ("convex_iterations", "--convex-iterations"),
                ("gain_iterations", "--gain-iterations"),
                ("iterations", "--iterations"),
                ("working_size", "--working-size"),
                ("saturation", "--saturation"),
            ],
        )
    })?;
    Ok(o)
}

/// The command line that reproduces a model: the folders' names and every
/// option that differs from its default (no output path, so the same
/// training gives the same bytes wherever it is written).
fn training_command(a: &ConstancyTrainArgs, o: &TrainOptions) -> String {
    let d = TrainOptions::default();
    let mut cmd = String::from("photoform constancy train");
    for p in &a.datasets {
        let name = p
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        cmd.push(' ');
        cmd.push_str(&name);
    }
    // `--flag value` for each field that differs from its default (as written).
    macro_rules! opt {
        ($($flag:literal => $field:ident),* $(,)?) => {$(
            let (v, dv) = (o.$field.to_string(), d.$field.to_string());
            if v != dv {
                cmd.push_str(&format!(" --{} {v}", $flag));
            }
        )*};
    }
    opt!(
        "bins" => bins,
        "bin-size" => bin_size,
        "filter-tv" => filter_tv,
        "filter-l2" => filter_l2,
        "bias-tv" => bias_tv,
        "bias-l2" => bias_l2,
        "convex-iterations" => convex_iterations,
        "iterations" => iterations,
        "gain-tv" => gain_tv,
        "gain-l2" => gain_l2,
        "gain-iterations" => gain_iterations,
        "working-size" => working_size,
        "saturation" => saturation,
        "black" => black,
    );
    if a.pixels.srgb {
        cmd.push_str(" --srgb");
    }
    cmd
}

pub(crate) fn run_train(a: &ConstancyTrainArgs, quiet: bool, force: bool) -> Result<Status> {
    let opts = train_options(a)?;
    if a.folds == 1 {
        bail!(
            "--folds 1: cross-validation needs at least 2 folds (0 for none, or for as many as --fold-file holds)"
        );
    }
    let mut inputs: Vec<&Path> = a.datasets.iter().map(|p| p.as_path()).collect();
    inputs.extend(a.fold_file.as_deref());
    if let Some(r) = &a.report {
        crate::output::refuse_same(&[("-o", &a.output), ("--report", r)])?;
    }
    let mut model_out = OutFile::claim(&a.output, &inputs, force)?;
    let mut report_out = a
        .report
        .as_deref()
        .map(|p| OutFile::claim(p, &inputs, force))
        .transpose()?;
    if a.report.is_some() && a.folds == 0 && a.fold_file.is_none() {
        bail!("--report holds the cross-validation results: give --folds (e.g. 3) or --fold-file");
    }
    let fold_text = a
        .fold_file
        .as_deref()
        .map(photoform::io::read_text)
        .transpose()?;
    let (set, groups) = load_sets(&a.datasets)?;
    let fold_table = match (&a.fold_file, &fold_text) {
        (Some(p), Some(text)) => {
            // Each image's dataset (its folder's name) and file stem: a row
            // `DATASET/NAME` picks that dataset's image.
            let lossy = |s: Option<&std::ffi::OsStr>| {
                s.map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_default()
            };
            // The folder's name as given (a link's own name), or for `.` and
            // `..` the real one.
            let folders: Vec<String> = a
                .datasets
                .iter()
                .map(|d| match d.file_name() {
                    Some(n) => lossy(Some(n)),
                    None => lossy(
                        std::fs::canonicalize(d)
                            .ok()
                            .as_deref()
                            .and_then(|r| r.file_name()),
                    ),
                })
                .collect();
            let named: Vec<(String, String)> = set
                .items
                .iter()
                .zip(&groups)
                .map(|(it, g)| (folders[*g].clone(), lossy(it.path.file_stem())))
                .collect();
            let named: Vec<(&str, &str)> = named
                .iter()
                .map(|(d, s)| (d.as_str(), s.as_str()))
                .collect();
            let t = ffcc::folds_from_table_in(text, p, &named)?;
            if a.folds != 0 && a.folds != t.labels.len() {
                bail!(
                    "--folds {}: {} holds {} folds ({}) for these images",
                    a.folds,
                    p.display(),
                    t.labels.len(),
                    t.labels.join(", ")
                );
            }
            Some(t)
        }
        _ => None,
    };
    let k = fold_table.as_ref().map_or(a.folds, |t| t.labels.len());
    // The folds, checked before any image is decoded.
    let n = set.items.len();
    let fold_of = if k >= 2 {
        if k > n {
            bail!("--folds {k}: more folds than the {n} images");
        }
        let fold_of = match &fold_table {
            Some(t) => t.fold_of.clone(),
            None => {
                let rule_of_folds: ffcc::FoldRule = a
                    .fold_rule
                    .parse()
                    .map_err(|e| flag(e, &[("fold_rule", "--fold-rule")]))?;
                ffcc::folds(&groups, k, rule_of_folds)
            }
        };
        // Every fold's complement must be able to train a model.
        let mut in_fold = vec![0usize; k];
        for f in &fold_of {
            in_fold[*f] += 1;
        }
        if let Some(f) = (0..k).find(|f| n - in_fold[*f] < 2) {
            let label = fold_table
                .as_ref()
                .map_or_else(|| f.to_string(), |t| t.labels[f].clone());
            bail!(
                "{}fold {label} holds {} of the {} images: the other folds leave {} to train on, and training needs at least 2",
                a.fold_file
                    .as_ref()
                    .map_or(String::new(), |p| format!("{}: ", p.display())),
                in_fold[f],
                n,
                n - in_fold[f]
            );
        }
        Some(fold_of)
    } else {
        None
    };
    use rayon::prelude::*;
    let images: Vec<Array3<f32>> = set
        .items
        .par_iter()
        .map(|it| read_item(it, a.pixels.srgb))
        .collect::<photoform::Result<_>>()?;
    let names: Vec<String> = set
        .items
        .iter()
        .map(|it| it.path.display().to_string())
        .collect();
    let samples: Vec<Sample<'_>> = images
        .iter()
        .zip(&set.items)
        .zip(&names)
        .map(|((img, it), name)| Sample {
            name,
            image: img.view(),
            truth: it.truth,
        })
        .collect();
    if samples.len() < 2 {
        bail!(
            "{}: {} image(s); training needs at least 2",
            set.path.display(),
            samples.len()
        );
    }
    let rule = EstimateOptions {
        saturation: opts.saturation,
        black: opts.black,
    };
    let mut report = None;
    if let Some(fold_of) = fold_of {
        let t = std::time::Instant::now();
        let (rule_name, where_from) = match (&a.fold_file, &fold_table) {
            (Some(p), Some(t)) => (
                "file".to_string(),
                format!(
                    "folds {} from {}{}",
                    t.labels.join(", "),
                    p.display(),
                    if t.unused > 0 {
                        format!(", where {} other names match no image here", t.unused)
                    } else {
                        String::new()
                    }
                ),
            ),
            _ => (a.fold_rule.clone(), format!("fold rule {}", a.fold_rule)),
        };
        let est = ffcc::cross_validate(&samples, &fold_of, &opts).context("cross-validation")?;
        let secs = t.elapsed().as_secs_f64();
        let errors: Vec<f64> = est
            .iter()
            .zip(&set.items)
            .map(|(e, it)| recovery_error(e.rgb, it.truth))
            .collect::<photoform::Result<_>>()?;
        let stats = recovery_stats(&errors).context("no image")?;
        if !quiet {
            say(&format!(
                "{}-fold cross-validation ({}) over {} images ({}; {:.1} s):",
                k,
                where_from,
                samples.len(),
                set.path.display(),
                secs
            ));
            say(&format!(
                "{:12} {:>7} {:>7} {:>8} {:>7} {:>8} {:>7}",
                "method", "mean", "median", "trimean", "best25", "worst25", "max"
            ));
            say(&format!(
                "{:12} {:7.3} {:7.3} {:8.3} {:7.3} {:8.3} {:7.3}",
                "ffcc",
                stats.mean,
                stats.median,
                stats.trimean,
                stats.best25,
                stats.worst25,
                stats.max
            ));
        }
        report = Some(serde_json::json!({
            "datasets": a.datasets.iter().map(|d| d.display().to_string()).collect::<Vec<_>>(),
            "images": samples.len(),
            "folds": k,
            "fold_rule": rule_name,
            "fold_file": a.fold_file.as_ref().map(|p| p.display().to_string()),
            "fold_labels": fold_table.as_ref().map(|t| t.labels.clone()),
            "seconds": secs,
            "stats": stats,
            "per_image": est.iter().zip(&set.items).zip(&errors).zip(&fold_of).map(|(((e, it), err), f)| serde_json::json!({
                "name": it.name,
                "fold": f,
                "estimate": e.rgb,
                "truth": it.truth,
                "error": err,
                "uncertainty": e.uncertainty,
            })).collect::<Vec<_>>(),
        }));
    }
    let t = std::time::Instant::now();
    let names: Vec<String> = a
        .datasets
        .iter()
        .map(|p| {
            p.file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default()
        })
        .collect();
    let model = ffcc::train(&samples, &opts, &training_command(a, &opts), &names)?;
    let secs = t.elapsed().as_secs_f64();
    let bytes = model.to_bytes();
    // The training error of the model written, for the summary line.
    let train_err: Vec<f64> = samples
        .par_iter()
        .zip(&set.items)
        .map(|(s, it)| recovery_error(model.estimate(s.image, &rule)?.rgb, it.truth))
        .collect::<photoform::Result<_>>()?;
    let ts = recovery_stats(&train_err).context("no image")?;
    // Both files written before either is put in place: a full disk leaves
    // neither (nor a model without its report).
    let model_file = model_out.prepare(|tmp| {
        std::fs::write(tmp, &bytes).map_err(|e| photoform::Error::io(tmp, e).into())
    })?;
    let report_file = match (&mut report_out, &report) {
        (Some(file), Some(r)) => Some(file.prepare_json(r)?),
        _ => None,
    };
    crate::output::Prepared::commit_all(std::iter::once(model_file).chain(report_file).collect())?;
    say(&format!(
        "trained on {} images in {:.1} s ({} convex + {} gain + {} expected-loss L-BFGS iterations; training error mean {:.3} / median {:.3} deg) -> {} ({} bytes)",
        samples.len(),
        secs,
        model.info().training.iterations[0],
        model.info().training.gain_iterations,
        model.info().training.iterations[1],
        ts.mean,
        ts.median,
        a.output.display(),
        bytes.len()
    ));
    Ok(Status::Success)
}
