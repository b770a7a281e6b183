//! `photoform ps`: batch photometric stereo. One dataset through the
//! pipeline: load, solve, integrability, integrate, evaluate, write.

use crate::{PsArgs, Status, output_names, progress, say};
use anyhow::{Context, Result, bail};
use ndarray::{Array3, Axis};
use photoform::integrate::Integration;
use photoform::integrate::{Camera, IntegrateOptions, Surface, depth_from_normals};
use photoform::io::Layout;
use photoform::io::{
    LoadOptions, load_dataset, mesh_from_depth, shaded_depth, write_colourmapped, write_exr,
    write_exr_depth, write_obj, write_ply, write_png,
};
use photoform::photometric::{ColourMode, Method};
use photoform::photometric::{
    DEFAULT_INTEGRABILITY_THRESHOLD, ErrorStats, NormalMap, SolveOptions, angular_error,
    error_stats, gradients_from_normals, integrability, solve,
};
use serde::Serialize;
use std::path::Path;
use std::path::PathBuf;
use std::time::Instant;

/// Batch photometric stereo: each dataset is processed and written to
/// `out/<name>/`, or reported and skipped.
///
/// # Errors
/// Only fatal errors; dataset failures give [`Status::PartialFailure`].
pub fn run_ps(datasets: &[PathBuf], out: &Path, cfg: &PsConfig, quiet: bool) -> Result<Status> {
    let names = output_names(datasets);
    let bar = progress(datasets.len(), quiet);
    let mut failed = 0usize;
    for (dataset, name) in datasets.iter().zip(&names) {
        bar.set_message(name.clone());
        match process_dataset(dataset, &out.join(name), cfg) {
            Ok(s) => {
                let err = s
                    .angular_error_deg
                    .map(|e| {
                        format!(
                            ", angular error mean {:.3} deg, median {:.3} deg",
                            e.mean, e.median
                        )
                    })
                    .unwrap_or_default();
                bar.suspend(|| {
                    say(&format!(
                        "{name}: {} images {}x{}, {} pixels solved ({}), {} integrability outliers{err} -> {}",
                        s.images,
                        s.width,
                        s.height,
                        s.pixels_solved,
                        s.method,
                        s.integrability_outliers,
                        out.join(name).display()
                    ))
                });
            }
            Err(e) => {
                failed += 1;
                bar.suspend(|| eprintln!("photoform: error: {}: {e:#}", dataset.display()));
            }
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(if failed == 0 {
        Status::Success
    } else {
        Status::PartialFailure
    })
}

/// Parses the `ps` flags shared with other front ends.
pub(crate) fn parse_ps(a: &PsArgs) -> Result<PsConfig> {
    let method: Method = a.method.parse()?;
    let integration: Integration = a.integrate.parse()?;
    let colour: ColourMode = a.colour.parse()?;
    let layout = match a.layout.as_str() {
        "auto" => None,
        l => Some(l.parse::<Layout>()?),
    };
    let saturation = match a.saturation.as_str() {
        "none" => None,
        s => Some(
            s.parse::<f32>()
                .ok()
                .filter(|v| v.is_finite() && *v > 0.0)
                .ok_or_else(|| {
                    anyhow::anyhow!("--saturation {s:?}: expected a positive number or none")
                })?,
        ),
    };
    if !(a.threshold.is_finite() && a.threshold >= 0.0) {
        bail!("--threshold {}: expected a number >= 0", a.threshold);
    }
    if !(a.light_z.is_finite() && a.light_z > 0.0) {
        bail!("--light-z {}: expected a positive number", a.light_z);
    }
    if !(a.integrability_threshold.is_finite() && a.integrability_threshold >= 0.0) {
        bail!(
            "--integrability-threshold {}: expected a number >= 0",
            a.integrability_threshold
        );
    }
    Ok(PsConfig {
        load: LoadOptions {
            layout,
            srgb: a.srgb,
            light_z: a.light_z,
            subtract_ambient: !a.keep_ambient,
            directx: a.directx,
        },
        solve: SolveOptions {
            method,
            shadow_threshold: a.threshold,
            saturation,
            colour,
            ..Default::default()
        },
        integrate: IntegrateOptions {
            method: integration,
            camera: a.cam.camera()?,
            k: a.cam.k,
            ..Default::default()
        },
        integrability_threshold: a.integrability_threshold,
        directx: a.directx,
    })
}

/// Everything `ps` needs, validated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PsConfig {
    /// Dataset loading.
    pub load: LoadOptions,
    /// The solve.
    pub solve: SolveOptions,
    /// Integration method and camera.
    pub integrate: IntegrateOptions,
    /// Integrability threshold on SE.
    pub integrability_threshold: f32,
    /// Write normal maps y-down.
    pub directx: bool,
}

impl Default for PsConfig {
    fn default() -> Self {
        PsConfig {
            load: LoadOptions::default(),
            solve: SolveOptions::default(),
            integrate: IntegrateOptions::default(),
            integrability_threshold: DEFAULT_INTEGRABILITY_THRESHOLD,
            directx: false,
        }
    }
}

impl PsConfig {
    /// Validates `ps` arguments.
    ///
    /// # Errors
    /// A usage error naming the flag and value.
    pub fn from_args(a: &PsArgs) -> Result<Self> {
        parse_ps(a)
    }
}

/// Wall-clock times of the stages, milliseconds.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Timings {
    /// Reading the dataset.
    pub load: f64,
    /// The normal solve.
    pub solve: f64,
    /// Gradients and the integrability check.
    pub integrability: f64,
    /// Integration.
    pub integrate: f64,
    /// Writing the outputs.
    pub write: f64,
    /// All of it.
    pub total: f64,
}

/// `summary.json`.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// Dataset folder name.
    pub dataset: String,
    /// Detected or forced layout.
    pub layout: String,
    /// Number of images.
    pub images: usize,
    /// Image width.
    pub width: usize,
    /// Image height.
    pub height: usize,
    /// Channels of the images as read.
    pub channels: usize,
    /// Bits per sample of the files.
    pub bits: u8,
    /// Solve method.
    pub method: String,
    /// Colour mode.
    pub colour: String,
    /// Shadow threshold and saturation (for `threshold`).
    pub shadow_threshold: f32,
    /// Saturation level, if any.
    pub saturation: Option<f32>,
    /// sRGB decoding on.
    pub srgb: bool,
    /// Whether light intensities were divided out.
    pub light_intensities: bool,
    /// Pixels solved.
    pub pixels_solved: usize,
    /// Pixels in the mask not solved.
    pub pixels_unsolved: usize,
    /// Pixels with SE above the threshold.
    pub integrability_outliers: usize,
    /// The SE threshold.
    pub integrability_threshold: f32,
    /// Integration method.
    pub integration: String,
    /// albedo.png = albedo / albedo_scale.
    pub albedo_scale: f32,
    /// `opengl` (y up) or `directx` (y down).
    pub normal_map: String,
    /// Angular error against ground truth, if the dataset has it.
    pub angular_error_deg: Option<ErrorStats>,
    /// Stage timings.
    pub timings_ms: Timings,
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// Processes one dataset and writes its outputs to `out` (replaced if it
/// exists). Nothing is left at `out` if any step fails.
///
/// # Errors
/// Any failure, with the file and reason.
pub fn process_dataset(dataset: &Path, out: &Path, cfg: &PsConfig) -> Result<Summary> {
    let t0 = Instant::now();
    let ds = load_dataset(dataset, &cfg.load)?;
    let t_load = ms(t0);

    let t = Instant::now();
    let nm = solve(
        ds.images.view(),
        &ds.lights,
        ds.mask.as_ref().map(|m| m.view()),
        &cfg.solve,
    )?;
    let t_solve = ms(t);

    let t = Instant::now();
    let grads = gradients_from_normals(nm.normals.view(), Some(nm.mask.view()))?;
    let integ = integrability(&grads, cfg.integrability_threshold)?;
    let t_int = ms(t);

    let t = Instant::now();
    let surface = if nm.pixels_solved > 0 {
        Some(depth_from_normals(
            nm.normals.view(),
            Some(nm.mask.view()),
            &cfg.integrate,
        )?)
    } else {
        None
    };
    let t_integrate = ms(t);

    let angular = match &ds.normals_gt {
        Some(gt) => {
            let mask = ds.mask.as_ref().map(|m| m.view());
            let e = angular_error(nm.normals.view(), gt.view(), mask)?;
            error_stats(e.iter())
        }
        None => None,
    };

    let (_, h, w, c) = ds.images.dim();
    let albedo_scale = albedo_scale(&nm);
    let mut summary = Summary {
        dataset: ds.name.clone(),
        layout: ds.layout.to_string(),
        images: ds.images.dim().0,
        width: w,
        height: h,
        channels: c,
        bits: ds.bits,
        method: cfg.solve.method.to_string(),
        colour: format!("{:?}", cfg.solve.colour).to_lowercase(),
        shadow_threshold: cfg.solve.shadow_threshold,
        saturation: cfg.solve.saturation,
        srgb: cfg.load.srgb,
        light_intensities: ds.lights.intensities().is_some(),
        pixels_solved: nm.pixels_solved,
        pixels_unsolved: nm.pixels_unsolved,
        integrability_outliers: integ.outliers,
        integrability_threshold: integ.threshold,
        integration: cfg.integrate.method.to_string(),
        albedo_scale,
        normal_map: if cfg.directx { "directx" } else { "opengl" }.into(),
        angular_error_deg: angular,
        timings_ms: Timings::default(),
    };

    let t = Instant::now();
    let tmp = staging_dir(out)?;
    let dir = tmp.path();

    let albedo = nm.albedo.mapv(|v| v / albedo_scale);
    write_png(&dir.join("albedo.png"), albedo.view(), 16)?;
    let mut normals = nm.normals.clone();
    if cfg.directx {
        normals.index_axis_mut(Axis(2), 1).mapv_inplace(|v| -v);
    }
    let encoded: Array3<f32> = normals.mapv(|v| if v.is_finite() { (v + 1.0) / 2.0 } else { 0.0 });
    write_png(&dir.join("normals.png"), encoded.view(), 16)?;
    write_exr(&dir.join("normals.exr"), normals.view(), "Y")?;
    write_colourmapped(
        &dir.join("integrability.png"),
        integ.se.view(),
        2.0 * cfg.integrability_threshold.max(1e-12),
    )?;
    if let Some(surface) = &surface {
        write_surface(
            dir,
            surface,
            Some(nm.normals.view()),
            Some(albedo.view()),
            &cfg.integrate.camera,
        )?;
    }
    summary.timings_ms = Timings {
        load: t_load,
        solve: t_solve,
        integrability: t_int,
        integrate: t_integrate,
        write: ms(t),
        total: ms(t0),
    };
    let json = serde_json::to_string_pretty(&summary)?;
    std::fs::write(dir.join("summary.json"), json + "\n").context("cannot write summary.json")?;

    if out.exists() {
        std::fs::remove_dir_all(out)
            .with_context(|| format!("cannot replace {}", out.display()))?;
    }
    let kept = tmp.keep();
    if let Err(e) = std::fs::rename(&kept, out) {
        let _ = std::fs::remove_dir_all(&kept);
        return Err(e).with_context(|| format!("cannot move the outputs to {}", out.display()));
    }
    Ok(summary)
}

/// Writes `depth.exr`, `depth.png` (a shaded rendering), `mesh.ply` and
/// `mesh.obj` for an integrated surface.
///
/// # Errors
/// Any write failure, naming the file.
/// A temporary folder beside `out` (its parent created), where outputs are
/// written before they are renamed into place.
pub(crate) fn staging_dir(out: &Path) -> Result<tempfile::TempDir> {
    let parent = out
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent)
        .with_context(|| format!("cannot create {}", parent.display()))?;
    tempfile::Builder::new()
        .prefix(".photoform-")
        .tempdir_in(parent)
        .with_context(|| format!("cannot create a temporary folder in {}", parent.display()))
}

pub fn write_surface(
    dir: &Path,
    surface: &Surface,
    normals: Option<ndarray::ArrayView3<'_, f32>>,
    colours: Option<ndarray::ArrayView3<'_, f32>>,
    camera: &Camera,
) -> Result<()> {
    write_exr_depth(&dir.join("depth.exr"), surface.depth.view())?;
    let shade = shaded_depth(surface.depth.view(), camera);
    write_png(&dir.join("depth.png"), shade.insert_axis(Axis(2)).view(), 8)?;
    let mesh = mesh_from_depth(surface.depth.view(), normals, colours, camera)?;
    write_ply(&dir.join("mesh.ply"), &mesh)?;
    write_obj(&dir.join("mesh.obj"), &mesh)?;
    Ok(())
}

/// The albedo's maximum over solved pixels (1 if none), so albedo.png uses
/// the full 16-bit range without clipping.
fn albedo_scale(nm: &NormalMap) -> f32 {
    let max = nm
        .albedo
        .iter()
        .filter(|v| v.is_finite())
        .fold(0.0f32, |a, &b| a.max(b));
    if max > 0.0 { max } else { 1.0 }
}
