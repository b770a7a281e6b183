//! The `photoform` command line: arguments, validated configuration, runs.
//!
//! `main.rs` only parses the arguments and maps the result to an exit code:
//! 0 everything succeeded, 1 some inputs failed (each reported, the rest
//! completed), 2 usage or fatal error.

mod colour;
mod constancy;
mod font;
mod intrinsic;
mod pipeline;

use anyhow::{Context, Result, bail};
use clap::{Args as ClapArgs, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use photoform::integrate::{Camera, IntegrateOptions, Integration, Intrinsics};
use photoform::io::{Layout, LoadOptions, write_generic_dataset};
use photoform::photometric::{
    Albedo, ColourMode, DEFAULT_INTEGRABILITY_THRESHOLD, Lights, Method, RenderOptions, Shape,
    SolveOptions, render, ring_lights,
};
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

pub use pipeline::{PsConfig, Summary, process_dataset};

/// photoform: image formation from the command line.
#[derive(Debug, Parser)]
#[command(name = "photoform", version, about, long_about = None)]
pub struct Args {
    /// Hide the progress bar.
    #[arg(long, short, global = true)]
    pub quiet: bool,
    /// Worker threads (default: all cores).
    #[arg(long, short, global = true, value_name = "N")]
    pub jobs: Option<usize>,
    /// The command.
    #[command(subcommand)]
    pub command: Command,
}

/// Sub-commands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Photometric stereo on one or more datasets (batch).
    Ps(PsArgs),
    /// Integrate a normal map into depth, a mesh and a shaded picture.
    Integrate(IntegrateArgs),
    /// Colour constancy: estimate and correct illuminants, evaluate on datasets.
    #[command(subcommand)]
    Constancy(ConstancyCommand),
    /// Colour spaces: convert images, one picture per channel, a labelled contact sheet.
    #[command(subcommand, visible_alias = "color")]
    Colour(ColourCommand),
    /// Intrinsic images: compose albedo x shading, recolour a material, decompose images.
    #[command(subcommand)]
    Intrinsic(IntrinsicCommand),
    /// Render a synthetic dataset in the generic layout.
    Render(RenderArgs),
    /// Render a synthetic scene, run the whole pipeline and report the error against truth.
    Demo(DemoArgs),
}

/// `photoform ps`.
#[derive(Debug, ClapArgs)]
pub struct PsArgs {
    /// Dataset folders.
    #[arg(required = true, value_name = "DATASET")]
    pub datasets: Vec<PathBuf>,
    /// Output folder; each dataset writes OUT/<name>/.
    #[arg(long, short, value_name = "OUT")]
    pub output: PathBuf,
    /// Solve method: least-squares, shadow-trick or threshold.
    #[arg(long, short, default_value = "least-squares")]
    pub method: String,
    /// Integration: column, row, average, frankot-chellappa, poisson, masked, discontinuity.
    #[arg(long, default_value = "average")]
    pub integrate: String,
    /// Camera and integration parameters.
    #[command(flatten)]
    pub cam: CameraArgs,
    /// Shadow threshold of `threshold` (observations <= this are dropped), in [0, 1] image units.
    #[arg(long, default_value_t = 0.0)]
    pub threshold: f32,
    /// Saturation level of `threshold` (observations >= this are dropped), or `none`.
    #[arg(long, default_value = "1.0")]
    pub saturation: String,
    /// Decode the images from sRGB to linear (default: values as stored).
    #[arg(long)]
    pub srgb: bool,
    /// Dataset layout: auto, generic, diligent, exercise, yale.
    #[arg(long, default_value = "auto")]
    pub layout: String,
    /// z of the exercise layout's light [X, Y, z].
    #[arg(long, default_value_t = photoform::io::dataset::EXERCISE_LIGHT_Z)]
    pub light_z: f64,
    /// Colour images: grey (BT.601 weights) or per-channel albedo.
    #[arg(long, default_value = "grey")]
    pub colour: String,
    /// Integrability threshold on the squared error.
    #[arg(long, default_value_t = DEFAULT_INTEGRABILITY_THRESHOLD)]
    pub integrability_threshold: f32,
    /// Write and read normal maps y-down (DirectX) instead of y-up (OpenGL).
    #[arg(long)]
    pub directx: bool,
    /// Yale B: keep the ambient image in (default: subtracted).
    #[arg(long)]
    pub keep_ambient: bool,
}

/// `photoform integrate`.
#[derive(Debug, ClapArgs)]
pub struct IntegrateArgs {
    /// Normal map: 16-bit (or 8-bit) PNG encoding (n + 1) / 2, or float EXR.
    #[arg(value_name = "NORMALS")]
    pub normals: PathBuf,
    /// Output folder.
    #[arg(long, short, value_name = "OUT")]
    pub output: PathBuf,
    /// Mask image (non-zero = inside); default: the pixels with a valid normal.
    #[arg(long)]
    pub mask: Option<PathBuf>,
    /// Method: masked, discontinuity, poisson, frankot-chellappa, average, column, row.
    #[arg(long, short, default_value = "masked")]
    pub method: String,
    /// Camera and integration parameters.
    #[command(flatten)]
    pub cam: CameraArgs,
    /// The normal map is y-down (DirectX).
    #[arg(long)]
    pub directx: bool,
    /// Image whose colours go on the mesh vertices (same size).
    #[arg(long)]
    pub colours: Option<PathBuf>,
}

/// The camera and integrator options shared by `ps` and `integrate`.
#[derive(Debug, Clone, ClapArgs)]
pub struct CameraArgs {
    /// Perspective camera for the integration: fx,fy,cx,cy in pixels.
    #[arg(long, value_name = "FX,FY,CX,CY", conflicts_with = "camera")]
    pub intrinsics: Option<String>,
    /// Perspective camera for the integration: a K.txt file (3x3 matrix).
    #[arg(long, value_name = "K.txt")]
    pub camera: Option<PathBuf>,
    /// Orthographic pixel size in depth units.
    #[arg(long, default_value_t = 1.0)]
    pub pitch: f64,
    /// Sharpness k of the discontinuity method.
    #[arg(long, default_value_t = photoform::integrate::DEFAULT_K)]
    pub k: f64,
}

impl CameraArgs {
    fn camera(&self) -> Result<Camera> {
        parse_camera(
            self.intrinsics.as_deref(),
            self.camera.as_deref(),
            self.pitch,
        )
    }
}

/// `photoform constancy ...`.
#[derive(Debug, Subcommand)]
pub enum ConstancyCommand {
    /// Estimate each image's illuminant, print it, write the corrected image and a before/after picture.
    Correct(ConstancyCorrectArgs),
    /// Evaluate methods on a dataset with ground truth (cc2018 or generic layout).
    Evaluate(ConstancyEvaluateArgs),
}

/// Method selection shared by the constancy commands.
#[derive(Debug, Clone, ClapArgs)]
pub struct ConstancyMethodArgs {
    /// grey-world, white-patch, shades-of-grey, general-grey-world, grey-edge-1, grey-edge-2 (or all, for evaluate).
    #[arg(long, short, default_value = "grey-world")]
    pub method: String,
    /// Minkowski norm p (default 6 where it applies).
    #[arg(long)]
    pub p: Option<f64>,
    /// Gaussian sigma in pixels (default 2 where it applies).
    #[arg(long)]
    pub sigma: Option<f64>,
    /// White-Patch: use this top percentile instead of the maximum.
    #[arg(long)]
    pub percentile: Option<f64>,
    /// Exclude pixels with any channel at or above this ([0, 1] units).
    #[arg(long, default_value_t = photoform::constancy::DEFAULT_SATURATION)]
    pub saturation: f32,
    /// Exclude pixels with every channel at or below this.
    #[arg(long, default_value_t = photoform::constancy::DEFAULT_BLACK)]
    pub black: f32,
    /// Decode sRGB to linear first (and re-encode the PNG outputs).
    #[arg(long)]
    pub srgb: bool,
}

/// `photoform constancy correct`.
#[derive(Debug, ClapArgs)]
pub struct ConstancyCorrectArgs {
    /// Images.
    #[arg(required = true, value_name = "IMAGE")]
    pub images: Vec<PathBuf>,
    /// Output folder.
    #[arg(long, short, value_name = "OUT")]
    pub output: PathBuf,
    /// Method and its parameters.
    #[command(flatten)]
    pub method: ConstancyMethodArgs,
    /// neutral (the illuminant becomes grey of its luminance) or exercise (every channel mean 128/255).
    #[arg(long, default_value = "neutral")]
    pub form: String,
    /// Clip the corrected values to [0, 1] (the PNG outputs are always clipped).
    #[arg(long)]
    pub clip: bool,
}

/// `photoform constancy evaluate`.
#[derive(Debug, ClapArgs)]
pub struct ConstancyEvaluateArgs {
    /// Dataset folder.
    #[arg(value_name = "DATASET")]
    pub dataset: PathBuf,
    /// Method and its parameters.
    #[command(flatten)]
    pub method: ConstancyMethodArgs,
    /// Also write the results (statistics and per-image errors) as JSON.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
}

/// `photoform colour ...`.
#[derive(Debug, Subcommand)]
pub enum ColourCommand {
    /// Convert images to a colour space (or back to RGB), writing the converted
    /// image (16-bit PNG or float EXR), one picture per channel and a contact sheet.
    Convert(ColourConvertArgs),
}

/// `photoform colour convert`.
#[derive(Debug, ClapArgs)]
pub struct ColourConvertArgs {
    /// Images (RGB; their stored values are converted, see --encoding for XYZ/Lab).
    #[arg(required = true, value_name = "IMAGE")]
    pub images: Vec<PathBuf>,
    /// Target: hsv, hsl, ycbcr, opponent, normalised-rgb, grey, grey-lightness,
    /// grey-average, grey-luminosity, grey-bt709, linear, srgb, xyz, lab,
    /// greys (every grey variant side by side), or rgb (with --from).
    #[arg(long)]
    pub to: String,
    /// What the images hold: rgb, or a space to convert back from (integer
    /// files hold the integer form this command writes).
    #[arg(long, default_value = "rgb")]
    pub from: String,
    /// Output folder.
    #[arg(long, short, value_name = "OUT")]
    pub output: PathBuf,
    /// Conventions: default, opencv or skimage (see the README's table).
    #[arg(long, default_value = "default")]
    pub preset: String,
    /// Y'CbCr luma weights: 601 or 709.
    #[arg(long)]
    pub standard: Option<String>,
    /// Y'CbCr range: full or studio.
    #[arg(long)]
    pub range: Option<String>,
    /// XYZ/Lab: the RGB side is linear or srgb (default: the preset's).
    #[arg(long)]
    pub encoding: Option<String>,
    /// Skip the contact sheet.
    #[arg(long)]
    pub no_sheet: bool,
}

/// `photoform intrinsic ...`.
#[derive(Debug, Subcommand)]
pub enum IntrinsicCommand {
    /// image = albedo x shading, optionally compared with an original.
    Compose(IntrinsicComposeArgs),
    /// Find the material's colour in an albedo, replace it, recompose; writes a side-by-side picture.
    #[command(visible_alias = "recolor")]
    Recolour(IntrinsicRecolourArgs),
    /// Split images into albedo and shading: retinex (one image each), weiss (a stack), ps (a dataset).
    Decompose(IntrinsicDecomposeArgs),
}

/// `photoform intrinsic compose`.
#[derive(Debug, ClapArgs)]
pub struct IntrinsicComposeArgs {
    /// Albedo image (RGB or grey).
    #[arg(long)]
    pub albedo: PathBuf,
    /// Shading image (grey, or the albedo's channels).
    #[arg(long)]
    pub shading: PathBuf,
    /// Output file (PNG for 8/16 bits, EXR for 32).
    #[arg(long, short, value_name = "FILE")]
    pub output: PathBuf,
    /// Report the reconstruction error against this image.
    #[arg(long)]
    pub original: Option<PathBuf>,
    /// Output bits: 8, 16 or 32 (float EXR); default the inputs' precision.
    #[arg(long)]
    pub bits: Option<u8>,
}

/// `photoform intrinsic recolour`.
#[derive(Debug, ClapArgs)]
pub struct IntrinsicRecolourArgs {
    /// Albedo image (RGB).
    #[arg(long)]
    pub albedo: PathBuf,
    /// Shading image.
    #[arg(long)]
    pub shading: PathBuf,
    /// The new colour, R,G,B in 0..255.
    #[arg(long, default_value = "0,255,0", visible_alias = "color")]
    pub colour: String,
    /// Object mask (default: where the albedo is not black).
    #[arg(long)]
    pub mask: Option<PathBuf>,
    /// Output folder.
    #[arg(long, short, value_name = "OUT")]
    pub output: PathBuf,
}

/// `photoform intrinsic decompose`.
#[derive(Debug, ClapArgs)]
pub struct IntrinsicDecomposeArgs {
    /// Images (retinex: each separately; weiss: one stack), or one dataset folder (ps).
    #[arg(required = true, value_name = "INPUT")]
    pub inputs: Vec<PathBuf>,
    /// retinex, weiss or ps.
    #[arg(long, default_value = "retinex")]
    pub method: String,
    /// Output folder.
    #[arg(long, short, value_name = "OUT")]
    pub output: PathBuf,
    /// Mask image (white = inside).
    #[arg(long)]
    pub mask: Option<PathBuf>,
    /// Retinex: log-grey steps above this are reflectance.
    #[arg(long, default_value_t = photoform::intrinsic::RetinexOptions::default().grey_threshold)]
    pub grey_threshold: f32,
    /// Retinex: chromaticity steps above this are reflectance.
    #[arg(long, default_value_t = photoform::intrinsic::RetinexOptions::default().chroma_threshold)]
    pub chroma_threshold: f32,
    /// Values at or below this are raised to it before the log.
    #[arg(long, default_value_t = photoform::intrinsic::DEFAULT_LOG_FLOOR)]
    pub log_floor: f32,
}

/// `photoform render`.
#[derive(Debug, ClapArgs)]
pub struct RenderArgs {
    /// Output dataset folder (generic layout).
    #[arg(long, short, value_name = "DIR")]
    pub output: PathBuf,
    /// Surface: sphere or bumps.
    #[arg(long, default_value = "sphere")]
    pub shape: String,
    /// Image size WxH or a single number for a square.
    #[arg(long, default_value = "256")]
    pub size: String,
    /// Number of lights on a ring around the view direction (plus one frontal light).
    #[arg(long, default_value_t = 12)]
    pub lights: usize,
    /// Elevation of the ring lights above the image plane, degrees.
    #[arg(long, default_value_t = 45.0)]
    pub elevation: f64,
    /// Albedo: a grey value, `r,g,b`, or `checker` (grey checkerboard).
    #[arg(long, default_value = "0.8")]
    pub albedo: String,
    /// Zero the pixels the surface shadows itself.
    #[arg(long)]
    pub cast_shadows: bool,
    /// Standard deviation of Gaussian noise.
    #[arg(long, default_value_t = 0.0)]
    pub noise: f32,
    /// Bits per sample of the images: 8, 16 (PNG) or 32 (float EXR).
    #[arg(long, default_value_t = 16)]
    pub bits: u8,
    /// Seed of the noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// `photoform demo`.
#[derive(Debug, ClapArgs)]
pub struct DemoArgs {
    /// Output folder.
    #[arg(long, short, default_value = "photoform-demo", value_name = "OUT")]
    pub output: PathBuf,
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// Everything succeeded.
    Success,
    /// Some inputs failed; the rest completed.
    PartialFailure,
}

impl From<Status> for ExitCode {
    fn from(s: Status) -> Self {
        match s {
            Status::Success => ExitCode::SUCCESS,
            Status::PartialFailure => ExitCode::from(1),
        }
    }
}

/// Runs the parsed command.
///
/// # Errors
/// Usage errors and fatal errors (exit 2). Failures of single datasets are
/// reported on stderr and give [`Status::PartialFailure`].
pub fn run(args: Args) -> Result<Status> {
    if let Some(n) = args.jobs {
        if n == 0 {
            bail!("--jobs must be at least 1");
        }
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
            .context("cannot start the worker threads")?;
    }
    match args.command {
        Command::Ps(ps) => {
            let cfg = PsConfig::from_args(&ps)?;
            run_ps(&ps.datasets, &ps.output, &cfg, args.quiet)
        }
        Command::Integrate(i) => run_integrate(&i),
        Command::Constancy(ConstancyCommand::Correct(c)) => constancy::run_correct(&c, args.quiet),
        Command::Constancy(ConstancyCommand::Evaluate(e)) => constancy::run_evaluate(&e),
        Command::Colour(ColourCommand::Convert(c)) => colour::run_convert(&c, args.quiet),
        Command::Intrinsic(IntrinsicCommand::Compose(c)) => intrinsic::run_compose(&c),
        Command::Intrinsic(IntrinsicCommand::Recolour(c)) => intrinsic::run_recolour(&c),
        Command::Intrinsic(IntrinsicCommand::Decompose(c)) => {
            intrinsic::run_decompose(&c, args.quiet)
        }
        Command::Render(r) => run_render(&r),
        Command::Demo(d) => run_demo(&d.output, args.quiet),
    }
}

fn progress(n: usize, quiet: bool) -> ProgressBar {
    let bar = ProgressBar::new(n as u64);
    if quiet || !std::io::stderr().is_terminal() {
        bar.set_draw_target(ProgressDrawTarget::hidden());
    }
    if let Ok(style) = ProgressStyle::with_template("{bar:30} {pos}/{len} {msg} [{elapsed}]") {
        bar.set_style(style);
    }
    bar
}

/// Prints a line to stdout; a closed pipe is not an error.
fn say(line: &str) {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{line}");
}

/// Runs `one` on every file with a progress bar: each success prints its
/// line, each failure is reported with the file's name and the rest go on;
/// [`Status::PartialFailure`] if any failed.
fn batch(files: &[PathBuf], quiet: bool, mut one: impl FnMut(&Path) -> Result<String>) -> Status {
    let bar = progress(files.len(), quiet);
    let mut failed = 0;
    for path in files {
        match one(path) {
            Ok(line) => bar.suspend(|| say(&line)),
            Err(e) => {
                failed += 1;
                bar.suspend(|| eprintln!("photoform: error: {}: {e:#}", path.display()));
            }
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    if failed == 0 {
        Status::Success
    } else {
        Status::PartialFailure
    }
}

/// Unique output names: the folder name, with `-2`, `-3` ... for repeats.
fn output_names(datasets: &[PathBuf]) -> Vec<String> {
    let mut seen = std::collections::HashMap::<String, usize>::new();
    datasets
        .iter()
        .map(|d| {
            let base = d
                .canonicalize()
                .unwrap_or_else(|_| d.clone())
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_else(|| "dataset".into());
            let k = seen.entry(base.clone()).or_insert(0);
            *k += 1;
            if *k == 1 { base } else { format!("{base}-{k}") }
        })
        .collect()
}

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

fn parse_size(s: &str) -> Result<(usize, usize)> {
    let bad = || anyhow::anyhow!("--size {s:?}: expected WxH or a single number");
    let (w, h) = match s.split_once(['x', 'X']) {
        Some((w, h)) => (
            w.trim().parse().map_err(|_| bad())?,
            h.trim().parse().map_err(|_| bad())?,
        ),
        None => {
            let v: usize = s.trim().parse().map_err(|_| bad())?;
            (v, v)
        }
    };
    if w == 0 || h == 0 || w > 16384 || h > 16384 {
        bail!("--size {s:?}: width and height must be in 1..=16384");
    }
    Ok((w, h))
}

fn parse_albedo(s: &str) -> Result<Albedo> {
    if s == "checker" {
        return Ok(Albedo::Checker {
            cell: 16,
            a: 0.85,
            b: 0.45,
        });
    }
    let vals: Vec<f32> = s
        .split(',')
        .map(|v| v.trim().parse::<f32>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| anyhow::anyhow!("--albedo {s:?}: expected a number, r,g,b or checker"))?;
    if vals.iter().any(|v| !(v.is_finite() && *v >= 0.0)) {
        bail!("--albedo {s:?}: values must be finite and >= 0");
    }
    match vals.as_slice() {
        [v] => Ok(Albedo::Constant(*v)),
        [r, g, b] => Ok(Albedo::Rgb([*r, *g, *b])),
        _ => bail!("--albedo {s:?}: expected 1 or 3 values"),
    }
}

fn run_render(r: &RenderArgs) -> Result<Status> {
    let (w, h) = parse_size(&r.size)?;
    if ![8, 16, 32].contains(&r.bits) {
        bail!("--bits {}: expected 8, 16 or 32", r.bits);
    }
    if r.lights < 2 {
        bail!(
            "--lights {}: need at least 2 ring lights (plus the frontal one)",
            r.lights
        );
    }
    if !(r.elevation > 0.0 && r.elevation <= 90.0) {
        bail!("--elevation {}: expected (0, 90] degrees", r.elevation);
    }
    let lights = ring_lights(r.lights, r.elevation, true)?;
    let opts = RenderOptions {
        height: h,
        width: w,
        shape: Shape::from_name(&r.shape)?,
        albedo: parse_albedo(&r.albedo)?,
        cast_shadows: r.cast_shadows,
        noise: r.noise,
        seed: r.seed,
        bits: (r.bits != 32).then_some(r.bits),
    };
    let scene = render(&lights, &opts)?;
    write_generic_dataset(
        &r.output,
        scene.images.view(),
        &scene.lights,
        Some(scene.mask.view()),
        Some(scene.normals.view()),
        r.bits,
    )?;
    say(&format!(
        "rendered {} {w}x{h} under {} lights -> {}",
        r.shape,
        lights.len(),
        r.output.display()
    ));
    Ok(Status::Success)
}

fn run_integrate(a: &IntegrateArgs) -> Result<Status> {
    use photoform::integrate::depth_from_normals;
    use photoform::io::{ReadOptions, read_image, read_mask, read_normal_map};
    let method: Integration = a.method.parse()?;
    let camera = a.cam.camera()?;
    if !(a.cam.k > 0.0 && a.cam.k.is_finite()) {
        bail!("--k {}: expected a positive number", a.cam.k);
    }
    let t0 = std::time::Instant::now();
    let normals = read_normal_map(&a.normals, a.directx)?;
    let (h, w, _) = normals.dim();
    let mask = match &a.mask {
        Some(p) => {
            let m = read_mask(p)?;
            if m.dim() != (h, w) {
                bail!(
                    "{}: mask is {}x{}, the normal map {} is {w}x{h}",
                    p.display(),
                    m.ncols(),
                    m.nrows(),
                    a.normals.display()
                );
            }
            Some(m)
        }
        None => None,
    };
    let colours = match &a.colours {
        Some(p) => {
            let img = read_image(p, &ReadOptions::default())?.data;
            if (img.dim().0, img.dim().1) != (h, w) {
                bail!(
                    "{}: colours are {}x{}, the normal map is {w}x{h}",
                    p.display(),
                    img.dim().1,
                    img.dim().0
                );
            }
            Some(img)
        }
        None => None,
    };
    let opts = IntegrateOptions {
        method,
        camera,
        k: a.cam.k,
        ..Default::default()
    };
    let t = std::time::Instant::now();
    let surface = depth_from_normals(normals.view(), mask.as_ref().map(|m| m.view()), &opts)?;
    let t_integrate = t.elapsed().as_secs_f64() * 1e3;
    let tmp = pipeline::staging_dir(&a.output)?;
    pipeline::write_surface(
        tmp.path(),
        &surface,
        Some(normals.view()),
        colours.as_ref().map(|c| c.view()),
        &camera,
    )?;
    let pixels = surface.mask.iter().filter(|&&m| m).count();
    let summary = serde_json::json!({
        "normals": a.normals.display().to_string(),
        "width": w,
        "height": h,
        "method": method.name(),
        "camera": match camera {
            Camera::Orthographic { pixel_pitch } => serde_json::json!({"model": "orthographic", "pixel_pitch": pixel_pitch}),
            Camera::Perspective(k) => serde_json::json!({"model": "perspective", "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy}),
        },
        "k": a.cam.k,
        "pixels": pixels,
        "components": surface.components,
        "iterations": surface.iterations,
        "timings_ms": {"integrate": t_integrate, "total": t0.elapsed().as_secs_f64() * 1e3},
    });
    std::fs::write(
        tmp.path().join("summary.json"),
        serde_json::to_string_pretty(&summary)? + "\n",
    )
    .context("cannot write summary.json")?;
    if a.output.exists() {
        std::fs::remove_dir_all(&a.output)
            .with_context(|| format!("cannot replace {}", a.output.display()))?;
    }
    let kept = tmp.keep();
    std::fs::rename(&kept, &a.output)
        .with_context(|| format!("cannot move the outputs to {}", a.output.display()))?;
    say(&format!(
        "{}: {} pixels in {} component(s) integrated ({}, {:.0} ms) -> {}",
        a.normals.display(),
        pixels,
        surface.components,
        method.name(),
        t_integrate,
        a.output.display()
    ));
    Ok(Status::Success)
}

/// The demo scene: Gaussian bumps with a checker albedo under 13 lights,
/// attached and cast shadows, 16-bit quantisation.
pub fn demo_scene() -> Result<(Lights, RenderOptions)> {
    let lights = ring_lights(12, 40.0, true)?;
    let opts = RenderOptions {
        height: 256,
        width: 256,
        shape: Shape::Bumps,
        albedo: Albedo::Checker {
            cell: 32,
            a: 0.85,
            b: 0.45,
        },
        cast_shadows: true,
        noise: 0.0,
        seed: 1,
        bits: Some(16),
    };
    Ok((lights, opts))
}

fn run_demo(out: &Path, quiet: bool) -> Result<Status> {
    let (lights, opts) = demo_scene()?;
    let scene = render(&lights, &opts)?;
    let data = out.join("scene");
    write_generic_dataset(
        &data,
        scene.images.view(),
        &scene.lights,
        Some(scene.mask.view()),
        Some(scene.normals.view()),
        16,
    )?;
    say(&format!(
        "demo: rendered {}x{} Gaussian bumps, checker albedo, {} lights, cast shadows, 16-bit -> {}",
        opts.width,
        opts.height,
        lights.len(),
        data.display()
    ));
    let results = out.join("results");
    let mut status = Status::Success;
    for method in Method::ALL {
        let cfg = PsConfig {
            solve: SolveOptions {
                method,
                ..Default::default()
            },
            ..PsConfig::default()
        };
        let dir = results.join(method.name());
        let s =
            process_dataset(&data, &dir, &cfg).with_context(|| format!("demo with {method}"))?;
        let Some(err) = s.angular_error_deg else {
            status = Status::PartialFailure;
            continue;
        };
        say(&format!(
            "  {:<14} mean angular error {:7.3} deg, median {:7.3} deg, {} integrability outliers, {:5.0} ms -> {}",
            method.name(),
            err.mean,
            err.median,
            s.integrability_outliers,
            s.timings_ms.total,
            dir.display()
        ));
    }
    let _ = quiet;
    Ok(status)
}

/// The camera from `--intrinsics fx,fy,cx,cy` or `--camera K.txt`, else
/// orthographic with `pitch`.
pub(crate) fn parse_camera(
    intrinsics: Option<&str>,
    k_file: Option<&Path>,
    pitch: f64,
) -> Result<Camera> {
    if let Some(s) = intrinsics {
        let v: Vec<f64> = s
            .split(',')
            .map(|x| x.trim().parse::<f64>())
            .collect::<std::result::Result<_, _>>()
            .map_err(|_| {
                anyhow::anyhow!("--intrinsics {s:?}: expected four numbers fx,fy,cx,cy")
            })?;
        let [fx, fy, cx, cy] = v.as_slice() else {
            bail!(
                "--intrinsics {s:?}: expected four numbers fx,fy,cx,cy, got {}",
                v.len()
            );
        };
        return Ok(Camera::Perspective(Intrinsics::from_matrix([
            [*fx, 0.0, *cx],
            [0.0, *fy, *cy],
            [0.0, 0.0, 1.0],
        ])?));
    }
    if let Some(path) = k_file {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        let v: Vec<f64> = text
            .split_whitespace()
            .map(|x| x.parse::<f64>())
            .collect::<std::result::Result<_, _>>()
            .map_err(|_| anyhow::anyhow!("{}: expected a 3x3 matrix of numbers", path.display()))?;
        if v.len() != 9 {
            bail!(
                "{}: expected a 3x3 matrix (9 numbers), got {}",
                path.display(),
                v.len()
            );
        }
        let k = [[v[0], v[1], v[2]], [v[3], v[4], v[5]], [v[6], v[7], v[8]]];
        return Ok(Camera::Perspective(
            Intrinsics::from_matrix(k)
                .with_context(|| format!("camera matrix in {}", path.display()))?,
        ));
    }
    let cam = Camera::Orthographic { pixel_pitch: pitch };
    if !(pitch > 0.0 && pitch.is_finite()) {
        bail!("--pitch {pitch}: expected a positive number");
    }
    Ok(cam)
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
