//! `photoform benchmark`: every chosen method on every dataset with ground
//! truth, scored as DiLiGenT scores (mean angular error over the mask, an
//! unknown truth or an unsolved pixel counting 90 degrees), with the
//! published figures beside ours, angular-error pictures, `benchmark.md` and
//! `benchmark.json`.

use crate::output::{Kind, OutDir, paths};
use crate::{BenchmarkArgs, Status, flag, say};
use anyhow::{Context, Result, bail};
use ndarray::ArrayView2;
use photoform::io::{Layout, LoadOptions, load_dataset, write_rgb8};
use photoform::photometric::{Method, SolveOptions, benchmark_error, error_stats, solve_stack};
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The ten DiLiGenT objects, in the benchmark's order.
pub const DILIGENT_OBJECTS: [&str; 10] = [
    "ball", "bear", "buddha", "cat", "cow", "goblet", "harvest", "pot1", "pot2", "reading",
];

/// The published methods: short name and reference.
pub const ANCHOR_METHODS: [(&str, &str); 5] = [
    ("L2", "least squares, the official baseline"),
    ("WG10", "Wu et al. 2010, low rank"),
    (
        "IA14",
        "Ikehata & Aizawa 2014, constrained bivariate regression",
    ),
    ("ST14", "Shi et al. 2014, bi-polynomial reflectance"),
    ("HS17", "Hui & Sankaranarayanan 2017, BRDF dictionary"),
];

/// Their per-object mean angular errors (degrees) on the full DiLiGenT
/// objects, rows in [`ANCHOR_METHODS`] order, columns in
/// [`DILIGENT_OBJECTS`] order (Shi et al., TPAMI 2019, and the methods'
/// papers; as listed in the shared data README).
#[rustfmt::skip]
pub const ANCHOR_FIGURES: [[f64; 10]; 5] = [
    [4.10, 8.39, 14.92, 8.41, 25.60, 18.50, 30.62, 8.89, 14.65, 19.80],
    [2.06, 6.50, 10.91, 6.73, 25.89, 15.70, 30.01, 7.18, 13.12, 15.39],
    [3.34, 7.11, 10.47, 6.74, 13.05, 9.71, 25.95, 6.64, 8.77, 14.19],
    [1.74, 6.12, 10.60, 6.12, 13.93, 10.09, 25.44, 6.51, 8.78, 13.63],
    [1.3, 5.6, 8.5, 4.9, 8.2, 7.6, 15.8, 5.2, 6.4, 12.1],
];

/// The DiLiGenT object a folder holds, from its name (`ballPNG` -> `ball`).
pub fn diligent_object(name: &str) -> Option<&'static str> {
    let n = name.to_ascii_lowercase();
    let n = n.strip_suffix("png").unwrap_or(&n);
    DILIGENT_OBJECTS.iter().copied().find(|o| *o == n)
}

/// One method on one dataset, as `benchmark.json` lists it.
#[derive(Debug, Clone, Serialize)]
pub struct BenchResult {
    /// The dataset's label (its folder name, with the parent folder when two
    /// names collide).
    pub dataset: String,
    /// The method's name.
    pub method: String,
    /// Mean angular error over the mask, degrees (unsolved pixels and
    /// unknown truth count 90).
    pub mean: f64,
    /// Median, degrees.
    pub median: f64,
    /// Wall-clock seconds of the solve.
    pub seconds: f64,
    /// Pixels scored (inside the mask).
    pub pixels: usize,
    /// Pixels inside the mask the method could not solve.
    pub unsolved: usize,
}

/// A dataset of the run.
#[derive(Debug, Clone, Serialize)]
struct BenchDataset {
    dataset: String,
    path: String,
    layout: String,
    images: usize,
    width: usize,
    height: usize,
    bits: u8,
    /// The DiLiGenT object, if the folder is one.
    object: Option<&'static str>,
}

/// A published method's figures on the run's DiLiGenT objects.
#[derive(Debug, Clone, Serialize)]
struct BenchAnchor {
    method: &'static str,
    reference: &'static str,
    /// `dataset label -> mean`, for the datasets that are DiLiGenT objects.
    results: Vec<(String, f64)>,
}

/// `benchmark.json`.
#[derive(Debug, Clone, Serialize)]
struct BenchReport {
    generator: &'static str,
    version: &'static str,
    results: Vec<BenchResult>,
    datasets: Vec<BenchDataset>,
    anchors: Vec<BenchAnchor>,
    /// The options every method ran with.
    options: serde_json::Value,
    /// Datasets that failed, with the reason.
    failed: Vec<(String, String)>,
}

/// Labels for the datasets: the folder name, qualified by its parent where
/// two names collide (`diligent/ballPNG`, `diligent-crop/ballPNG`).
fn labels(datasets: &[PathBuf]) -> Vec<String> {
    let name = |d: &Path| {
        let c = d.canonicalize().unwrap_or_else(|_| d.to_path_buf());
        let base = c
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "dataset".into());
        let parent = c
            .parent()
            .and_then(|p| p.file_name())
            .map(|n| n.to_string_lossy().into_owned());
        (base, parent)
    };
    let names: Vec<_> = datasets.iter().map(|d| name(d)).collect();
    let mut out: Vec<String> = names
        .iter()
        .map(|(b, p)| {
            let dup = names.iter().filter(|(o, _)| o == b).count() > 1;
            match (dup, p) {
                (true, Some(p)) => format!("{p}/{b}"),
                _ => b.clone(),
            }
        })
        .collect();
    // Still equal (same parent names): number them.
    for i in 0..out.len() {
        let mut k = 2;
        while out[..i].contains(&out[i]) {
            out[i] = format!("{}-{k}", names[i].0);
            k += 1;
        }
    }
    out
}

/// Parses `--method` (repeatable, comma-separated; `all` for every method).
fn methods(list: &[String]) -> Result<Vec<Method>> {
    let mut out = Vec::new();
    for item in list.iter().flat_map(|s| s.split(',')).map(str::trim) {
        if item.is_empty() {
            continue;
        }
        if item.eq_ignore_ascii_case("all") {
            for m in Method::ALL {
                if !out.contains(&m) {
                    out.push(m);
                }
            }
            continue;
        }
        let m: Method = item
            .parse()
            .map_err(|e| flag(e, &[("method", "--method")]))?;
        if !out.contains(&m) {
            out.push(m);
        }
    }
    if out.is_empty() {
        bail!("--method: no method given; expected all or names like trimmed,lobes");
    }
    Ok(out)
}

pub(crate) fn run_benchmark(a: &BenchmarkArgs, quiet: bool, force: bool) -> Result<Status> {
    let methods = methods(&a.method)?;
    let (robust, clip) = crate::commands::ps::parse_robust(&a.robust)?;
    let layout = match a.layout.as_str() {
        "auto" => None,
        l => Some(l.parse::<Layout>()?),
    };
    let load = LoadOptions {
        layout,
        srgb: a.srgb,
        pack: true,
        ..Default::default()
    };
    if !(a.error_max.is_finite() && a.error_max > 0.0) {
        bail!(
            "--error-max {}: expected a number of degrees > 0",
            a.error_max
        );
    }
    let base = SolveOptions {
        robust,
        ..Default::default()
    };
    base.check()?;
    let inputs = paths(&a.datasets);
    let mut out = OutDir::claim(&a.output, &inputs, "benchmark", Kind::Result, force)?;
    let stage = out.stage()?;
    let labels = labels(&a.datasets);
    let mut results = Vec::new();
    let mut datasets = Vec::new();
    let mut failed = Vec::new();
    for (path, label) in a.datasets.iter().zip(&labels) {
        match bench_dataset(
            path,
            label,
            &load,
            &base,
            clip,
            &methods,
            stage.path(),
            a.error_max,
        ) {
            Ok((d, r)) => {
                if !quiet {
                    let line: Vec<String> = r
                        .iter()
                        .map(|r| format!("{} {:.2}", r.method, r.mean))
                        .collect();
                    eprintln!("{label}: {}", line.join(", "));
                }
                datasets.push(d);
                results.extend(r);
            }
            Err(e) => {
                let msg = crate::error_line(Some(path), &e);
                eprintln!("{label}: error: {msg}");
                failed.push((label.clone(), msg));
            }
        }
    }
    if datasets.is_empty() {
        bail!("no dataset could be benchmarked");
    }
    let anchors: Vec<BenchAnchor> = ANCHOR_METHODS
        .iter()
        .zip(&ANCHOR_FIGURES)
        .map(|((m, r), v)| BenchAnchor {
            method: m,
            reference: r,
            results: datasets
                .iter()
                .filter_map(|d| {
                    let o = d.object?;
                    let i = DILIGENT_OBJECTS.iter().position(|x| *x == o)?;
                    Some((d.dataset.clone(), v[i]))
                })
                .collect(),
        })
        .collect();
    let md = table(&datasets, &methods, &results, &anchors);
    let report = BenchReport {
        generator: "photoform",
        version: env!("CARGO_PKG_VERSION"),
        results,
        datasets,
        anchors,
        options: serde_json::json!({
            "clip": match clip { None => serde_json::json!("auto"), Some(c) => serde_json::json!(c) },
            "robust": robust,
            "srgb": a.srgb,
            "error_max": a.error_max,
        }),
        failed,
    };
    let json = serde_json::to_string_pretty(&report)? + "\n";
    let p = stage.path().join("benchmark.json");
    std::fs::write(&p, json).map_err(|e| photoform::Error::io(&p, e))?;
    let p = stage.path().join("benchmark.md");
    std::fs::write(&p, &md).map_err(|e| photoform::Error::io(&p, e))?;
    out.commit_files(stage)?;
    println!("{md}");
    say(&format!("benchmark -> {}", a.output.display()));
    Ok(if report.failed.is_empty() {
        Status::Success
    } else {
        Status::PartialFailure
    })
}

#[allow(clippy::too_many_arguments)]
fn bench_dataset(
    path: &Path,
    label: &str,
    load: &LoadOptions,
    base: &SolveOptions,
    clip: Option<Option<f32>>,
    methods: &[Method],
    stage: &Path,
    error_max: f32,
) -> Result<(BenchDataset, Vec<BenchResult>)> {
    let ds = load_dataset(path, load)?;
    let Some(gt) = ds.normals_gt.as_ref() else {
        bail!(
            "{} has no ground-truth normals (DiLiGenT Normal_gt.mat, or normals_gt.exr / normals_gt.png)",
            path.display()
        );
    };
    let mask = ds.mask.as_ref().map(|m| m.view());
    let dir = stage.join(label.replace(['/', '\\'], "-"));
    std::fs::create_dir_all(&dir).map_err(|e| photoform::Error::io(&dir, e))?;
    let mut results = Vec::new();
    for &method in methods {
        let opts = SolveOptions {
            method,
            clip: clip.unwrap_or_else(|| ds.layout.default_clip()),
            ..*base
        };
        let t = Instant::now();
        let nm = solve_stack(&ds.images, &ds.lights, mask, &opts)?;
        let seconds = t.elapsed().as_secs_f64();
        let err = benchmark_error(nm.normals.view(), gt.view(), mask)?;
        let stats = error_stats(err.iter())
            .with_context(|| format!("{}: the mask is empty", path.display()))?;
        write_error_map(
            &dir.join(format!("{method}-error.png")),
            err.view(),
            error_max,
        )?;
        results.push(BenchResult {
            dataset: label.to_string(),
            method: method.to_string(),
            mean: stats.mean,
            median: stats.median,
            seconds,
            pixels: stats.count,
            unsolved: nm.pixels_unsolved,
        });
    }
    let (n, h, w, _) = ds.images.dim();
    Ok((
        BenchDataset {
            dataset: label.to_string(),
            path: path.display().to_string(),
            layout: ds.layout.to_string(),
            images: n,
            width: w,
            height: h,
            bits: ds.bits,
            object: diligent_object(&ds.name),
        },
        results,
    ))
}

/// The Markdown tables: datasets x methods with the average and seconds,
/// then the published figures on the DiLiGenT objects among them.
fn table(
    datasets: &[BenchDataset],
    methods: &[Method],
    results: &[BenchResult],
    anchors: &[BenchAnchor],
) -> String {
    let get = |d: &str, m: Method| {
        results
            .iter()
            .find(|r| r.dataset == d && r.method == m.name())
    };
    let mut s =
        String::from("Mean angular error (degrees; unsolved pixels count 90)\n\n| dataset |");
    for m in methods {
        let _ = write!(s, " {m} |");
    }
    s.push_str("\n|---|");
    s.push_str(&"---:|".repeat(methods.len()));
    s.push('\n');
    for d in datasets {
        let _ = write!(s, "| {} |", d.dataset);
        for &m in methods {
            match get(&d.dataset, m) {
                Some(r) => {
                    let _ = write!(s, " {:.2} |", r.mean);
                }
                None => s.push_str(" - |"),
            }
        }
        s.push('\n');
    }
    s.push_str("| **average** |");
    for &m in methods {
        let v: Vec<f64> = datasets
            .iter()
            .filter_map(|d| get(&d.dataset, m).map(|r| r.mean))
            .collect();
        let _ = write!(
            s,
            " **{:.2}** |",
            v.iter().sum::<f64>() / v.len().max(1) as f64
        );
    }
    s.push_str("\n| seconds |");
    for &m in methods {
        let t: f64 = datasets
            .iter()
            .filter_map(|d| get(&d.dataset, m).map(|r| r.seconds))
            .sum();
        let _ = write!(s, " {t:.2} |");
    }
    s.push('\n');
    let objects: Vec<&BenchDataset> = datasets.iter().filter(|d| d.object.is_some()).collect();
    if !objects.is_empty() {
        s.push_str(
            "\nPublished figures on the full DiLiGenT objects (8-bit crops lose precision: \
             compare a crop with its own L2 figure)\n\n| dataset |",
        );
        for a in anchors {
            let _ = write!(s, " {} |", a.method);
        }
        s.push_str(" best here |\n|---|");
        s.push_str(&"---:|".repeat(anchors.len() + 1));
        s.push('\n');
        for d in &objects {
            let _ = write!(s, "| {} |", d.dataset);
            for a in anchors {
                match a.results.iter().find(|(n, _)| *n == d.dataset) {
                    Some((_, v)) => {
                        let _ = write!(s, " {v:.2} |");
                    }
                    None => s.push_str(" - |"),
                }
            }
            let best = methods
                .iter()
                .filter_map(|&m| get(&d.dataset, m).map(|r| (r.mean, m)))
                .min_by(|a, b| a.0.total_cmp(&b.0));
            match best {
                Some((v, m)) => {
                    let _ = writeln!(s, " {v:.2} ({m}) |");
                }
                None => s.push_str(" - |\n"),
            }
        }
    }
    s
}

/// Writes an angular-error map: the errors through the viridis colour map
/// from 0 to `max_deg` (black outside the mask), with a labelled scale bar
/// on a white panel to the right.
///
/// # Errors
/// A write failure, naming the file.
pub(crate) fn write_error_map(path: &Path, err: ArrayView2<'_, f32>, max_deg: f32) -> Result<()> {
    const PANEL: usize = 76;
    const PX: f32 = 12.0;
    let (h, w) = err.dim();
    let ch = h.max(120);
    let cw = w + PANEL;
    let mut rgb = vec![255u8; ch * cw * 3];
    for r in 0..ch {
        for c in 0..w {
            let o = (r * cw + c) * 3;
            let v = if r < h { err[[r, c]] } else { f32::NAN };
            let px = if v.is_finite() {
                photoform::io::colourmap(v / max_deg)
            } else {
                [0, 0, 0]
            };
            rgb[o..o + 3].copy_from_slice(&px);
        }
    }
    // The bar: top = max_deg, bottom = 0.
    let (top, bottom) = (8usize, ch - 8);
    let (x0, x1) = (w + 8, w + 22);
    for r in top..bottom {
        let t = 1.0 - (r - top) as f32 / (bottom - top - 1).max(1) as f32;
        let px = photoform::io::colourmap(t);
        for c in x0..x1 {
            let o = (r * cw + c) * 3;
            rgb[o..o + 3].copy_from_slice(&px);
        }
    }
    let lh = crate::font::line_height(PX);
    let label = |v: f32| format!("{v:.0}°");
    for (v, y) in [
        (max_deg, top),
        (max_deg / 2.0, (top + bottom) / 2 - lh / 2),
        (0.0, bottom - lh),
    ] {
        crate::font::draw(&mut rgb, cw, x1 + 4, y, &label(v), PX, [0, 0, 0]);
    }
    crate::font::draw(
        &mut rgb,
        cw,
        x1 + 4,
        top + lh + 2,
        "deg",
        PX * 0.8,
        [90, 90, 90],
    );
    write_rgb8(path, cw, ch, &rgb)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn objects_from_folder_names() {
        assert_eq!(diligent_object("ballPNG"), Some("ball"));
        assert_eq!(diligent_object("pot2PNG"), Some("pot2"));
        assert_eq!(diligent_object("Cow"), Some("cow"));
        assert_eq!(diligent_object("sphere"), None);
    }

    #[test]
    fn method_lists() {
        assert_eq!(methods(&["all".into()]).unwrap(), Method::ALL.to_vec());
        assert_eq!(
            methods(&["trimmed,lobes".into(), "trimmed".into()]).unwrap(),
            vec![Method::Trimmed, Method::Lobes]
        );
        let e = methods(&["nope".into()]).unwrap_err().to_string();
        assert!(e.contains("--method") && e.contains("nope"), "{e}");
        assert!(methods(&[",".into()]).is_err());
    }

    #[test]
    fn colliding_names_get_their_parent() {
        let d = tempfile::tempdir().unwrap();
        for p in ["a/ballPNG", "b/ballPNG", "c/bearPNG"] {
            std::fs::create_dir_all(d.path().join(p)).unwrap();
        }
        let l = labels(&[
            d.path().join("a/ballPNG"),
            d.path().join("b/ballPNG"),
            d.path().join("c/bearPNG"),
        ]);
        assert_eq!(l, vec!["a/ballPNG", "b/ballPNG", "bearPNG"]);
    }
}
