//! `photoform ps`: batch photometric stereo. One dataset through the
//! pipeline: load, solve, integrability, integrate, evaluate, write.

use crate::output::{OutDir, paths};
use crate::{Commit, PsArgs, RobustArgs, Status, batch, flag, output_names};
use anyhow::{Result, bail};
use ndarray::Axis;
use photoform::integrate::Integration;
use photoform::integrate::{Camera, IntegrateOptions, Surface, depth_from_normals};
use photoform::integrate::{
    DEFAULT_INTEGRABILITY_THRESHOLD, gradients_from_normals, integrability, mesh_from_depth,
    shaded_depth,
};
use photoform::io::{
    Layout, LoadOptions, MaskChoice, StagedStack, encode_normal_map, load_dataset,
    write_colourmapped, write_exr, write_exr_depth, write_obj, write_ply, write_png,
};
use photoform::photometric::{
    ColourMode, Lights, Method, RejectOptions, Robust, auto_mask, estimate_intensities,
    reject_images,
};
use photoform::photometric::{
    ErrorStats, NormalMap, SolveOptions, angular_error, auto_mask_of_max, error_stats, solve_bands,
    solve_stack,
};
use serde::Serialize;
use std::path::Path;
use std::time::Instant;

/// The result names: the datasets' (see [`output_names`]), or `--name`
/// for a single dataset (a plain folder name, not one photoform uses).
fn ps_names(a: &PsArgs) -> Result<Vec<String>> {
    let Some(name) = &a.name else {
        return Ok(output_names(&a.datasets));
    };
    if a.datasets.len() != 1 {
        bail!(
            "--name {name}: names the result of one dataset, got {}",
            a.datasets.len()
        );
    }
    let reserved = crate::output::reserved(name);
    if name.is_empty()
        || name == "."
        || name == ".."
        || name.contains(['/', '\0'])
        || (cfg!(windows) && name.contains('\\'))
        || reserved
    {
        bail!(
            "--name {name:?}: expected a plain folder name (no path separator, not . or .., not index.html \
             and not starting with {})",
            crate::output::MARKER
        );
    }
    Ok(vec![name.clone()])
}

/// The inputs of a run: the datasets and the files named by `--lights`
/// and `--mask FILE` (an output never overwrites or lies inside them).
fn ps_inputs(a: &PsArgs) -> Vec<&Path> {
    let mut v = paths(&a.datasets);
    v.extend(a.lights.as_deref());
    if let Some(m) = a.mask.as_deref()
        && !matches!(m, "auto" | "none")
    {
        v.push(Path::new(m));
    }
    v
}

/// Batch photometric stereo: each dataset is processed in a staging folder
/// and renamed to `OUT/<name>/`, or reported and skipped.
///
/// # Errors
/// Usage and output errors (exit 2): an output that overlaps a dataset, a
/// result folder holding files photoform did not write, an output that
/// cannot be written. Dataset failures give [`Status::PartialFailure`].
pub fn run_ps(a: &PsArgs, cfg: &PsConfig, quiet: bool, force: bool) -> Result<Status> {
    let names = ps_names(a)?;
    let inputs = ps_inputs(a);
    let mut out = OutDir::collection(&a.output, &inputs, "ps", force)?;
    for name in &names {
        out.check_folder(name)?;
    }
    out.check_file("index.html")?;
    let status = batch(
        &a.datasets,
        &names,
        &mut out,
        Commit::Folder,
        quiet,
        |dataset, dir, name| {
            let s = process_dataset(dataset, dir, cfg)?;
            let err = s
                .angular_error_deg
                .map(|e| {
                    format!(
                        ", angular error mean {:.3} deg, median {:.3} deg",
                        e.mean, e.median
                    )
                })
                .unwrap_or_default();
            let note = s
                .note
                .as_ref()
                .map(|n| format!("\n{name}: {n}"))
                .unwrap_or_default();
            let chosen = s
                .selected
                .as_ref()
                .map(|sel| {
                    let rows: Vec<String> = sel
                        .iter()
                        .map(|x| {
                            format!(
                                "\n  {:24} {:9.5} {:9.5} {:9.5}",
                                x.image, x.direction[0], x.direction[1], x.direction[2]
                            )
                        })
                        .collect();
                    format!("\n{name}: {} images chosen:{}", sel.len(), rows.concat())
                })
                .unwrap_or_default();
            Ok(format!(
                "{name}: {} images {}x{}, {} pixels solved ({}), {} integrability outliers{err} -> {}{note}{chosen}",
                s.images,
                s.width,
                s.height,
                s.pixels_solved,
                s.method,
                s.integrability_outliers,
                dir.display()
            ))
        },
    )?;
    write_index(&mut out)?;
    Ok(status)
}

/// Writes `OUT/index.html`, the gallery of the folder's results (this
/// run's and earlier ones').
fn write_index(out: &mut OutDir) -> Result<()> {
    let mut done: Vec<String> = std::fs::read_dir(out.path())
        .map(|rd| {
            rd.filter_map(|e| e.ok())
                .filter(|e| e.path().join("summary.json").is_file())
                .filter_map(|e| e.file_name().to_str().map(String::from))
                .filter(|n| !n.starts_with('.'))
                .collect()
        })
        .unwrap_or_default();
    done.sort_by(|a, b| photoform::io::natural_cmp(a, b));
    if !done.is_empty() {
        let html = crate::gallery::index_html(out.path(), &done)?;
        let stage = out.stage()?;
        let p = stage.path().join("index.html");
        std::fs::write(&p, html).map_err(|e| photoform::Error::io(&p, e))?;
        out.commit_files(stage)?;
    }
    Ok(())
}

/// `ps` of one dataset as a task of a distributed batch
/// (`photoform.dask.process`): the output folder is held only to check the
/// result's name and stage it, and again to commit it (waiting while other
/// tasks hold it), so tasks on several workers share one `-o` folder. The
/// result, `summary.json` and `index.html` are those of `ps`.
///
/// # Errors
/// As `ps` for one dataset; more or fewer than one dataset is an error.
pub fn run_ps_task(a: &PsArgs, cfg: &PsConfig, force: bool) -> Result<Summary> {
    let [dataset] = a.datasets.as_slice() else {
        bail!(
            "a ps task takes exactly one dataset, got {}",
            a.datasets.len()
        );
    };
    let names = ps_names(a)?;
    let name = &names[0];
    let inputs = ps_inputs(a);
    let stage = {
        let out = OutDir::collection_waiting(&a.output, &inputs, "ps", force)?;
        out.check_folder(name)?;
        out.check_file("index.html")?;
        out.stage()?
    };
    let summary = process_dataset(dataset, stage.path(), cfg)?;
    let mut out = OutDir::collection_waiting(&a.output, &inputs, "ps", force)?;
    out.check_folder(name)?;
    out.check_file("index.html")?;
    out.commit_folder(stage, name)?;
    write_index(&mut out)?;
    Ok(summary)
}

/// The top of `error.png`'s colour scale, degrees (as `benchmark`'s default).
pub const ERROR_MAX: f32 = 45.0;

/// `--preset`: the defaults of the flags not given.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Preset {
    /// The best result: masked integration.
    Default,
    /// The course exercise's behaviour: least squares, average path
    /// integration, light z = 0.5, values as stored.
    Exercise,
}

impl Preset {
    /// Parses `default` or `exercise`.
    ///
    /// # Errors
    /// Another name.
    pub fn parse(s: &str) -> Result<Preset> {
        match s {
            "default" => Ok(Preset::Default),
            "exercise" => Ok(Preset::Exercise),
            _ => bail!("--preset {s:?}: expected default or exercise"),
        }
    }
}

/// The integration options' names as flags.
pub(crate) const CAMERA_FLAGS: &[(&str, &str)] = &[
    ("k", "--k"),
    ("pixel_pitch", "--pitch"),
    ("intrinsics", "--intrinsics"),
];

/// Parses the `ps` flags shared with other front ends.
pub(crate) fn parse_ps(a: &PsArgs) -> Result<PsConfig> {
    let preset = Preset::parse(&a.preset)?;
    let method: Method = a.method.as_deref().unwrap_or("least-squares").parse()?;
    let integration: Integration = match (&a.integrate, preset) {
        (Some(i), _) => i.parse()?,
        (None, Preset::Default) => Integration::Masked,
        (None, Preset::Exercise) => Integration::Average,
    };
    let colour: ColourMode = a.colour.parse()?;
    let layout = match a.layout.as_str() {
        "auto" => None,
        l => Some(l.parse::<Layout>()?),
    };
    let saturation = match a.saturation.as_str() {
        "none" => None,
        s => Some(s.parse::<f32>().map_err(|_| {
            anyhow::anyhow!("--saturation {s:?}: expected a positive number or none")
        })?),
    };
    if !(a.integrability_threshold.is_finite() && a.integrability_threshold >= 0.0) {
        bail!(
            "--integrability-threshold {}: expected a number >= 0",
            a.integrability_threshold
        );
    }
    let load = LoadOptions {
        layout,
        lights: a.lights.clone(),
        srgb: a.srgb,
        light_z: a.light_z,
        subtract_ambient: !a.keep_ambient,
        directx: a.directx,
        // Set per dataset from `--mask` (process_dataset).
        mask: MaskChoice::Dataset,
        pack: true,
        skip_images: false,
    };
    load.check()
        .map_err(|e| flag(e, &[("light_z", "--light-z")]))?;
    let (robust, clip) = parse_robust(&a.robust)?;
    let reject = RejectOptions {
        min_lit_fraction: a.min_lit_fraction,
        ..Default::default()
    };
    reject
        .check()
        .map_err(|e| flag(e, &[("min_lit_fraction", "--min-lit-fraction")]))?;
    let solve = SolveOptions {
        method,
        shadow_threshold: a.threshold,
        saturation,
        colour,
        robust,
        clip: clip.flatten(),
        ..Default::default()
    };
    solve.check().map_err(|e| {
        flag(
            e,
            &[
                ("shadow_threshold", "--threshold"),
                ("saturation", "--saturation"),
            ],
        )
    })?;
    let integrate = IntegrateOptions {
        method: integration,
        camera: a.cam.camera()?,
        k: a.cam.k,
        ..Default::default()
    };
    integrate.check().map_err(|e| flag(e, CAMERA_FLAGS))?;
    Ok(PsConfig {
        load,
        solve,
        clip,
        integrate,
        integrability_threshold: a.integrability_threshold,
        directx: a.directx,
        outputs: Outputs::parse(a.outputs.as_deref(), a.no_mesh)?,
        reject: a.reject.then_some(reject),
        estimate_intensities: a.estimate_intensities,
        max_memory: a
            .max_memory
            .as_deref()
            .map(|m| {
                photoform::limits::parse_size(m)
                    .filter(|&b| b > 0)
                    .ok_or_else(|| {
                        anyhow::anyhow!("--max-memory {m:?}: expected a size like 512M or 4G")
                    })
            })
            .transpose()?,
        images: a.images.as_deref().map(parse_index_list).transpose()?,
        spread: a.spread,
        mask: match a.mask.as_deref() {
            None if preset == Preset::Exercise => MaskSource::DatasetOrNone,
            None => MaskSource::DatasetOrAuto,
            Some("auto") => MaskSource::Auto,
            Some("none") => MaskSource::None,
            Some(f) => {
                let p = std::path::PathBuf::from(f);
                if !p.is_file() {
                    bail!("--mask {f}: not auto, none or an existing image file");
                }
                MaskSource::File(p)
            }
        },
    })
}

/// The robust methods' flags and `--clip` (`None` for `auto`), checked.
pub(crate) fn parse_robust(a: &RobustArgs) -> Result<(Robust, Option<Option<f32>>)> {
    let robust = Robust {
        trim_dark: a.trim_dark,
        trim_bright: a.trim_bright,
        max_iterations: a.max_iterations,
        tolerance: a.tolerance,
        cauchy_c: a.cauchy_c,
        huber_k: a.huber_k,
        tukey_c: a.tukey_c,
        lobe_starts: a.lobe_starts,
        lobe_spread: a.lobe_spread,
        lobe_propagate: a.lobe_propagate,
        lobe_profile: a.lobe_profile,
        lobe_bright: a.lobe_bright,
    };
    robust.check().map_err(|e| {
        flag(
            e,
            &[
                ("trim_dark", "--trim-dark"),
                ("trim_bright", "--trim-bright"),
                ("max_iterations", "--max-iterations"),
                ("tolerance", "--tolerance"),
                ("cauchy_c", "--cauchy-c"),
                ("huber_k", "--huber-k"),
                ("tukey_c", "--tukey-c"),
                ("lobe_starts", "--lobe-starts"),
                ("lobe_spread", "--lobe-spread"),
                ("lobe_propagate", "--lobe-propagate"),
                ("lobe_profile", "--lobe-profile"),
                ("lobe_bright", "--lobe-bright"),
            ],
        )
    })?;
    let clip = match a.clip.trim() {
        "auto" => None,
        "none" => Some(None),
        s => match s.parse::<f32>() {
            Ok(v) if v.is_finite() && v > 0.0 => Some(Some(v)),
            _ => bail!("--clip {s:?}: expected a number > 0, none or auto"),
        },
    };
    Ok((robust, clip))
}

/// Everything `ps` needs, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct PsConfig {
    /// Dataset loading.
    pub load: LoadOptions,
    /// The solve.
    pub solve: SolveOptions,
    /// `--clip`: `None` for `auto` (the layout's recipe, see
    /// [`Layout::default_clip`]), else the level or no clip.
    pub clip: Option<Option<f32>>,
    /// Integration method and camera.
    pub integrate: IntegrateOptions,
    /// Integrability threshold on SE.
    pub integrability_threshold: f32,
    /// Write normal maps y-down.
    pub directx: bool,
    /// The files to write.
    pub outputs: Outputs,
    /// Image rejection before the solve (`--reject`).
    pub reject: Option<RejectOptions>,
    /// Estimate the light intensities from the images (`--estimate-intensities`).
    pub estimate_intensities: bool,
    /// `--max-memory`: the memory budget in bytes.
    pub max_memory: Option<u64>,
    /// Where the object mask comes from (`--mask`).
    pub mask: MaskSource,
    /// `--images`: the indices to solve with.
    pub images: Option<Vec<usize>>,
    /// `--spread N`.
    pub spread: Option<usize>,
}

/// Parses `--images`: comma-separated indices and inclusive ranges
/// (`0-9,12`), 0-based, each at most once.
///
/// # Errors
/// A piece that is not an index or a range, a reversed range, a repeat.
pub fn parse_index_list(s: &str) -> Result<Vec<usize>> {
    let mut out = Vec::new();
    for piece in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let bad =
            || anyhow::anyhow!("--images {s:?}: {piece:?} is not an index or a range like 0-9");
        let (a, b) = match piece.split_once('-') {
            Some((a, b)) => (
                a.trim().parse::<usize>().map_err(|_| bad())?,
                b.trim().parse::<usize>().map_err(|_| bad())?,
            ),
            None => {
                let v = piece.parse::<usize>().map_err(|_| bad())?;
                (v, v)
            }
        };
        if b < a {
            bail!("--images {s:?}: the range {piece} runs backwards");
        }
        if b - a > photoform::limits::MAX_IMAGES {
            bail!("--images {s:?}: the range {piece} is longer than any stack");
        }
        for k in a..=b {
            if out.contains(&k) {
                bail!("--images {s:?}: image {k} is listed twice");
            }
            out.push(k);
        }
    }
    if out.is_empty() {
        bail!("--images {s:?}: no index given");
    }
    Ok(out)
}

/// `--mask`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum MaskSource {
    /// The dataset's own mask, else the automatic one (the default).
    DatasetOrAuto,
    /// The dataset's own mask, else none (`--preset exercise`).
    DatasetOrNone,
    /// Always the automatic mask.
    Auto,
    /// No mask.
    None,
    /// A mask file.
    File(std::path::PathBuf),
}

impl Default for PsConfig {
    fn default() -> Self {
        PsConfig {
            load: LoadOptions::default(),
            solve: SolveOptions::default(),
            clip: None,
            integrate: IntegrateOptions::default(),
            integrability_threshold: DEFAULT_INTEGRABILITY_THRESHOLD,
            directx: false,
            outputs: Outputs::default(),
            reject: None,
            estimate_intensities: false,
            max_memory: None,
            mask: MaskSource::DatasetOrAuto,
            images: None,
            spread: None,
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

/// An image `--images` / `--spread` chose.
#[derive(Debug, Clone, Serialize)]
pub struct Selected {
    /// Its file name.
    pub image: String,
    /// Its light's direction.
    pub direction: [f64; 3],
}

/// An image `--reject` dropped.
#[derive(Debug, Clone, Serialize)]
pub struct Dropped {
    /// Its file name.
    pub image: String,
    /// Why.
    pub reason: String,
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
    /// Writing the outputs: the output stage's wall time beyond the
    /// integration (the files of the normals are written while the depth
    /// is integrated).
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
    /// The grey clip level, if any.
    pub clip: Option<f32>,
    /// The robust method's parameters (robust methods only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub robust: Option<Robust>,
    /// Images dropped by `--reject`, with the reason.
    pub dropped: Vec<Dropped>,
    /// sRGB decoding on.
    pub srgb: bool,
    /// Whether light intensities were divided out.
    pub light_intensities: bool,
    /// `--images` / `--spread`: the images solved with, in the order
    /// chosen, with their lights.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub selected: Option<Vec<Selected>>,
    /// Where the mask came from: `dataset`, `auto` (written as mask.png),
    /// `file` or `none`.
    pub mask: String,
    /// The automatic mask's threshold on the per-pixel maximum.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mask_threshold: Option<f32>,
    /// `--estimate-intensities`: the estimated `[r, g, b]` per image (mean 1
    /// per channel), also in `lights.txt`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub estimated_intensities: Option<Vec<[f64; 3]>>,
    /// Pixels solved.
    pub pixels_solved: usize,
    /// Pixels in the mask not solved.
    pub pixels_unsolved: usize,
    /// `lobes --lobe-profile N`: the fitted diffuse profile `h` at `n·l =
    /// j / 8`, `j = 0..=8`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub diffuse_profile: Option<Vec<f64>>,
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
    /// The files written.
    pub outputs: Vec<String>,
    /// Stage timings.
    pub timings_ms: Timings,
    /// A remark for the user (meshes skipped for their size).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// Processes one dataset and writes its outputs into the folder `dir`
/// (a staging folder: the caller renames it into place).
///
/// # Errors
/// Any failure, with the file and reason; a dataset where no pixel can be
/// solved is an error too.
pub fn process_dataset(dataset: &Path, dir: &Path, cfg: &PsConfig) -> Result<Summary> {
    let t0 = Instant::now();
    // The images are read with the mask they will be solved on, keeping
    // only its pixels; an automatic mask needs them all, and packs after.
    let mut load = cfg.load.clone();
    load.mask = match &cfg.mask {
        MaskSource::DatasetOrAuto | MaskSource::DatasetOrNone => MaskChoice::Dataset,
        MaskSource::None | MaskSource::Auto => MaskChoice::Ignore,
        MaskSource::File(f) => MaskChoice::File(f.clone()),
    };
    // A memory budget the in-memory run would exceed: stage the images in
    // a temporary file and solve in bands.
    let banded = match cfg.max_memory {
        Some(budget) => {
            let probe = LoadOptions {
                skip_images: true,
                ..load.clone()
            };
            let meta = load_dataset(dataset, &probe)?;
            if meta.images.is_unread() && in_memory_bytes(&meta, cfg) > budget as u128 {
                Some((meta, budget))
            } else {
                None
            }
        }
        None => None,
    };
    let (mut ds, staged) = match banded {
        Some((meta, budget)) => {
            let staged = stage_bands(&meta, dir, cfg, budget)?;
            (meta, Some(staged))
        }
        None => (load_dataset(dataset, &load)?, None),
    };
    let t_load = ms(t0);
    let mut auto_level = None;
    let mask_used = match &cfg.mask {
        MaskSource::DatasetOrAuto | MaskSource::DatasetOrNone if ds.mask.is_some() => "dataset",
        MaskSource::DatasetOrNone | MaskSource::None => "none",
        MaskSource::Auto | MaskSource::DatasetOrAuto if staged.is_some() => {
            let max = staged.as_ref().and_then(|s| s.max());
            match max.map(auto_mask_of_max) {
                Some(Ok((m, level))) => {
                    ds.mask = Some(m);
                    auto_level = Some(level);
                    "auto"
                }
                Some(Err(e)) if cfg.mask == MaskSource::Auto => return Err(e.into()),
                _ => "none",
            }
        }
        MaskSource::Auto | MaskSource::DatasetOrAuto => match auto_mask(&ds.images) {
            Ok((m, level)) => {
                ds.images = ds.images.pack(&m)?;
                ds.mask = Some(m);
                auto_level = Some(level);
                "auto"
            }
            Err(e) if cfg.mask == MaskSource::Auto => return Err(e.into()),
            // By default a stack where no object stands out (black, flat)
            // is solved without a mask, and the solve says what is wrong.
            Err(_) => "none",
        },
        MaskSource::File(_) => "file",
    };

    // --images, then --spread among them.
    let mut selected = None;
    if cfg.images.is_some() || cfg.spread.is_some() {
        let mut idx: Vec<usize> = cfg
            .images
            .clone()
            .unwrap_or_else(|| (0..ds.names.len()).collect());
        if let Some(&k) = idx.iter().find(|&&k| k >= ds.names.len()) {
            bail!(
                "--images: index {k} is out of range: {} has {} images (0 to {})",
                ds.name,
                ds.names.len(),
                ds.names.len() - 1
            );
        }
        if let Some(n) = cfg.spread {
            let among = ds.lights.subset(&idx)?;
            let pick = among
                .spread(n)
                .map_err(|e| anyhow::anyhow!("--spread {n}: {e}"))?;
            idx = pick.iter().map(|&p| idx[p]).collect();
        }
        ds.lights = ds.lights.subset(&idx)?;
        ds.images = ds.images.select(&idx)?;
        ds.names = idx.iter().map(|&k| ds.names[k].clone()).collect();
        selected = Some(
            ds.names
                .iter()
                .zip(ds.lights.directions())
                .map(|(n, d)| Selected {
                    image: n.clone(),
                    direction: *d,
                })
                .collect::<Vec<_>>(),
        );
    }
    let t = Instant::now();
    let mut opts = cfg.solve;
    opts.clip = cfg.clip.unwrap_or_else(|| ds.layout.default_clip());
    let mut dropped = Vec::new();
    let kept = match &cfg.reject {
        Some(r) => {
            let mask = ds.mask.as_ref().map(|m| m.view());
            let rej = reject_images(&ds.images, &ds.lights, mask, r)?;
            dropped = rej
                .dropped
                .iter()
                .map(|(k, why)| Dropped {
                    image: ds.names.get(*k).cloned().unwrap_or_else(|| k.to_string()),
                    reason: why.clone(),
                })
                .collect();
            let images = ds.images.select(&rej.kept)?;
            let lights = ds.lights.subset(&rej.kept)?;
            let names: Vec<String> = rej.kept.iter().map(|&k| ds.names[k].clone()).collect();
            Some((images, lights, names))
        }
        None => None,
    };
    let (images, lights, kept_names) = match &kept {
        Some((i, l, n)) => (i, l.clone(), n.clone()),
        None => (&ds.images, ds.lights.clone(), ds.names.clone()),
    };
    let estimated = if cfg.estimate_intensities {
        let e = estimate_intensities(images, &lights, ds.mask.as_ref().map(|m| m.view()))?;
        let rows: Vec<Vec<f64>> = e.iter().map(|r| r.to_vec()).collect();
        Some((
            Lights::new(lights.directions())?.with_intensities(&rows)?,
            e,
        ))
    } else {
        None
    };
    let lights = match &estimated {
        Some((l, _)) => l.clone(),
        None => lights,
    };
    let nm = match &staged {
        Some(st) => solve_bands(
            st.dim(),
            &lights,
            ds.mask.as_ref().map(|m| m.view()),
            &opts,
            st.bands(),
            |i| st.band(i),
        )?,
        None => solve_stack(images, &lights, ds.mask.as_ref().map(|m| m.view()), &opts)?,
    };
    // The images are not needed past the solve: free them before the
    // integration and the writers allocate theirs.
    let solved_with = images.dim().0;
    drop(kept);
    let (n_images, h, w, c) = staged.as_ref().map_or(ds.images.dim(), |s| s.dim());
    let band_note = staged.as_ref().map(|s| {
        format!(
            "solved in {} bands of up to {} rows (--max-memory; {} per band, staged {})",
            s.bands().len(),
            s.bands().iter().map(|(a, b)| b - a).max().unwrap_or(0),
            photoform::limits::human(s.band_bytes() as u128),
            if s.direct() {
                "with direct I/O"
            } else {
                "through the page cache"
            }
        )
    });
    drop(staged);
    ds.images = photoform::photometric::Stack::default();
    let t_solve = ms(t);

    let t = Instant::now();
    let grads = gradients_from_normals(nm.normals.view(), Some(nm.mask.view()))?;
    let integ = integrability(&grads, cfg.integrability_threshold)?;
    drop(grads);
    let t_int = ms(t);

    // Depth only when a file needs it (its solve is the biggest buffer).
    let depth_fits = cfg.max_memory.is_none_or(|b| {
        let need = output_bytes(h, w, nm.albedo.dim().2) + integration_bytes(&nm.mask);
        need <= b as u128
    });
    let needs_surface = nm.pixels_solved > 0 && cfg.outputs.needs_depth() && depth_fits;

    let error_map = match &ds.normals_gt {
        Some(gt) => {
            let mask = ds.mask.as_ref().map(|m| m.view());
            Some(angular_error(nm.normals.view(), gt.view(), mask)?)
        }
        None => None,
    };
    let angular = error_map.as_ref().and_then(|e| error_stats(e.iter()));

    let albedo_scale = albedo_scale(&nm);
    let mut summary = Summary {
        dataset: ds.name.clone(),
        layout: ds.layout.to_string(),
        images: n_images,
        width: w,
        height: h,
        channels: c,
        bits: ds.bits,
        method: cfg.solve.method.to_string(),
        colour: format!("{:?}", cfg.solve.colour).to_lowercase(),
        shadow_threshold: cfg.solve.shadow_threshold,
        saturation: cfg.solve.saturation,
        clip: opts.clip,
        robust: cfg.solve.method.is_robust().then_some(cfg.solve.robust),
        dropped,
        srgb: cfg.load.srgb,
        light_intensities: lights.intensities().is_some(),
        estimated_intensities: estimated.as_ref().map(|(_, e)| e.clone()),
        selected,
        mask: mask_used.into(),
        mask_threshold: auto_level,
        pixels_solved: nm.pixels_solved,
        pixels_unsolved: nm.pixels_unsolved,
        diffuse_profile: nm.diffuse_profile.clone(),
        integrability_outliers: integ.outliers,
        integrability_threshold: integ.threshold,
        integration: cfg.integrate.method.to_string(),
        albedo_scale,
        normal_map: if cfg.directx { "directx" } else { "opengl" }.into(),
        angular_error_deg: angular,
        outputs: Vec::new(),
        timings_ms: Timings::default(),
        note: None,
    };

    if nm.pixels_solved == 0 {
        bail!(
            "no pixel could be solved ({} pixels in the mask, {} images): the images are black, \
             shadowed or saturated everywhere",
            nm.pixels_unsolved,
            n_images
        );
    }
    let t = Instant::now();
    let albedo = nm.albedo.mapv(|v| v / albedo_scale);
    let o = &cfg.outputs;
    let (nm, integ, error_map) = (&nm, &integ, &error_map);
    // The files are independent: they are encoded and written in parallel,
    // those of the normals while the depth is integrated (on the ball, one
    // after another and after the integration they took 150 ms, twice the
    // solve and the integration together). Within `--max-memory` they are
    // written one at a time, after the integration, as each encoder holds
    // a copy of its picture. The first failure, in this order, is the one
    // reported.
    let parallel = cfg.max_memory.is_none();
    let mut jobs: Vec<Job<'_>> = Vec::new();
    if o.albedo {
        jobs.push(Box::new(|| {
            Ok(write_png(&dir.join("albedo.png"), albedo.view(), 16)?)
        }));
    }
    if o.normals_png {
        jobs.push(Box::new(|| {
            let (encoded, _) = encode_normal_map(nm.normals.view(), cfg.directx);
            Ok(write_png(&dir.join("normals.png"), encoded.view(), 16)?)
        }));
    }
    if o.normals_exr {
        jobs.push(Box::new(|| {
            let path = dir.join("normals.exr");
            if cfg.directx {
                let (_, normals) = encode_normal_map(nm.normals.view(), true);
                Ok(write_exr(&path, normals.view(), "Y")?)
            } else {
                Ok(write_exr(&path, nm.normals.view(), "Y")?)
            }
        }));
    }
    if o.integrability {
        jobs.push(Box::new(|| {
            Ok(write_colourmapped(
                &dir.join("integrability.png"),
                integ.se.view(),
                2.0 * cfg.integrability_threshold.max(1e-12),
            )?)
        }));
    }
    let auto_mask = match (&ds.mask, mask_used) {
        (Some(m), "auto") => Some(m),
        _ => None,
    };
    if let Some(m) = auto_mask {
        jobs.push(Box::new(move || {
            let img = m.mapv(|v| if v { 1.0f32 } else { 0.0 });
            Ok(write_png(
                &dir.join("mask.png"),
                img.insert_axis(Axis(2)).view(),
                8,
            )?)
        }));
    }
    if let Some((l, e)) = &estimated {
        let mut text = String::from(
            "# photoform ps --estimate-intensities: directions as given, relative intensities (mean 1) estimated\n\
             # <file> <x> <y> <z> <r> <g> <b>\n",
        );
        for (k, name) in kept_names.iter().enumerate() {
            let d = l.directions()[k];
            text += &format!(
                "{name} {:.6} {:.6} {:.6} {:.6} {:.6} {:.6}\n",
                d[0], d[1], d[2], e[k][0], e[k][1], e[k][2]
            );
        }
        jobs.push(Box::new(move || {
            let path = dir.join("lights.txt");
            std::fs::write(&path, text).map_err(|e| photoform::Error::io(&path, e))?;
            Ok(())
        }));
    }
    let error_png = match (o.error, error_map) {
        (true, Some(e)) => Some(e),
        _ => None,
    };
    if let Some(e) = error_png {
        jobs.push(Box::new(move || {
            crate::commands::benchmark::write_error_map(&dir.join("error.png"), e.view(), ERROR_MAX)
        }));
    }
    let integrate = || -> Result<(Option<Surface>, f64)> {
        let t = Instant::now();
        let surface = if needs_surface {
            Some(depth_from_normals(
                nm.normals.view(),
                Some(nm.mask.view()),
                &cfg.integrate,
            )?)
        } else {
            None
        };
        Ok((surface, ms(t)))
    };
    let (integrated, written) = if parallel {
        rayon::join(integrate, || run_jobs(jobs, true))
    } else {
        let integrated = integrate();
        (integrated, run_jobs(jobs, false))
    };
    let (surface, t_integrate) = integrated?;
    written?;

    let mut jobs: Vec<Job<'_>> = Vec::new();
    if let Some(surface) = &surface {
        summary.note = surface_note(surface, o);
        let albedo = &albedo;
        jobs.push(Box::new(move || {
            write_surface(
                dir,
                surface,
                Some(nm.normals.view()),
                Some(albedo.view()),
                &cfg.integrate.camera,
                o,
                parallel,
            )
        }));
    }
    let mut notes: Vec<String> = summary.note.take().into_iter().collect();
    notes.extend(band_note);
    if !depth_fits && cfg.outputs.needs_depth() {
        notes.push(format!(
            "depth not integrated: with the outputs it needs about {}, above --max-memory",
            photoform::limits::human(
                output_bytes(h, w, nm.albedo.dim().2) + integration_bytes(&nm.mask)
            )
        ));
    }
    summary.note = (!notes.is_empty()).then(|| notes.join("; "));
    summary.outputs = o.names(surface.as_ref().map(mesh_pixels));
    let extra = [
        (auto_mask.is_some(), "mask.png"),
        (estimated.is_some(), "lights.txt"),
        (error_png.is_some(), "error.png"),
        (o.overview, "overview.png"),
    ];
    for (written, name) in extra {
        if written {
            let at = summary.outputs.len() - 1;
            summary.outputs.insert(at, name.into());
        }
    }
    if o.overview {
        let title = format!(
            "{}: {} images, {}, {} pixels solved",
            ds.name, solved_with, cfg.solve.method, nm.pixels_solved
        );
        let (albedo, surface) = (&albedo, &surface);
        jobs.push(Box::new(move || {
            write_overview(
                dir,
                &title,
                nm,
                albedo.view(),
                integ.se.view(),
                surface.as_ref(),
                error_map.as_ref().map(|e| e.view()),
                cfg,
            )
        }));
    }
    run_jobs(jobs, parallel)?;
    summary.timings_ms = Timings {
        load: t_load,
        solve: t_solve,
        integrability: t_int,
        integrate: t_integrate,
        write: (ms(t) - t_integrate).max(0.0),
        total: ms(t0),
    };
    let json = serde_json::to_string_pretty(&summary)?;
    let path = dir.join("summary.json");
    std::fs::write(&path, json + "\n").map_err(|e| photoform::Error::io(&path, e))?;
    Ok(summary)
}

/// Writes what `outputs` asks of an integrated surface: `depth.exr`,
/// `depth.png` (a shaded rendering), `mesh.ply` and `mesh.obj`, in
/// parallel or one after another; [`surface_note`] says when meshes are
/// left out for their size.
///
/// # Errors
/// Any write failure, naming the file.
pub(crate) fn write_surface(
    dir: &Path,
    surface: &Surface,
    normals: Option<ndarray::ArrayView3<'_, f32>>,
    colours: Option<ndarray::ArrayView3<'_, f32>>,
    camera: &Camera,
    outputs: &Outputs,
    parallel: bool,
) -> Result<()> {
    let (ply, obj) = outputs.meshes(mesh_pixels(surface));
    let mesh = if ply || obj {
        Some(mesh_from_depth(
            surface.depth.view(),
            normals,
            colours,
            camera,
        )?)
    } else {
        None
    };
    let mut jobs: Vec<Job<'_>> = Vec::new();
    if outputs.depth_exr {
        jobs.push(Box::new(|| {
            Ok(write_exr_depth(
                &dir.join("depth.exr"),
                surface.depth.view(),
            )?)
        }));
    }
    if outputs.depth_png {
        jobs.push(Box::new(|| {
            let shade = shaded_depth(surface.depth.view(), camera);
            Ok(write_png(
                &dir.join("depth.png"),
                shade.insert_axis(Axis(2)).view(),
                8,
            )?)
        }));
    }
    if let Some(mesh) = &mesh {
        if ply {
            jobs.push(Box::new(move || {
                Ok(write_ply(&dir.join("mesh.ply"), mesh)?)
            }));
        }
        if obj {
            jobs.push(Box::new(move || {
                Ok(write_obj(&dir.join("mesh.obj"), mesh)?)
            }));
        }
    }
    run_jobs(jobs, parallel)
}

/// The note of [`write_surface`]: meshes left out for their size.
pub(crate) fn surface_note(surface: &Surface, outputs: &Outputs) -> Option<String> {
    let pixels = mesh_pixels(surface);
    let (ply, obj) = outputs.meshes(pixels);
    (outputs.mesh_auto && !ply && !obj).then(|| {
        format!(
            "meshes not written: {pixels} vertices is above the default limit of {MESH_AUTO_LIMIT} \
             (--outputs all,mesh writes them)"
        )
    })
}

/// One output file to write.
type Job<'a> = Box<dyn FnOnce() -> Result<()> + Send + 'a>;

/// Runs the writers, in parallel (rayon; each writes through its own
/// temporary file) or one after another, and returns the first error in
/// the jobs' order.
fn run_jobs(jobs: Vec<Job<'_>>, parallel: bool) -> Result<()> {
    use rayon::prelude::*;
    if !parallel {
        return jobs.into_iter().try_for_each(|job| job());
    }
    let results: Vec<Result<()>> = jobs.into_par_iter().map(|job| job()).collect();
    results.into_iter().collect()
}

/// `overview.png`: albedo, the normal map and its components, the
/// integrability error, the shaded depth and the error map, cropped to the
/// solved pixels' bounding box (5 % margin) before the panels are built.
#[allow(clippy::too_many_arguments)]
fn write_overview(
    dir: &Path,
    title: &str,
    nm: &NormalMap,
    albedo: ndarray::ArrayView3<'_, f32>,
    se: ndarray::ArrayView2<'_, f32>,
    surface: Option<&Surface>,
    error_map: Option<ndarray::ArrayView2<'_, f32>>,
    cfg: &PsConfig,
) -> Result<()> {
    use ndarray::s;
    let (h, w) = nm.mask.dim();
    let (mut r0, mut r1, mut c0, mut c1) = (usize::MAX, 0, usize::MAX, 0);
    for ((r, c), &m) in nm.mask.indexed_iter() {
        if m {
            (r0, r1, c0, c1) = (r0.min(r), r1.max(r + 1), c0.min(c), c1.max(c + 1));
        }
    }
    let (rows, cols) = if r0 < r1 {
        let (mh, mw) = ((r1 - r0) / 20 + 1, (c1 - c0) / 20 + 1);
        (
            r0.saturating_sub(mh)..(r1 + mh).min(h),
            c0.saturating_sub(mw)..(c1 + mw).min(w),
        )
    } else {
        (0..h, 0..w)
    };
    fn crop<'a>(
        a: ndarray::ArrayView2<'a, f32>,
        rows: &std::ops::Range<usize>,
        cols: &std::ops::Range<usize>,
    ) -> ndarray::ArrayView2<'a, f32> {
        a.slice_move(s![rows.clone(), cols.clone()])
    }
    let mut panels = vec![crate::gallery::Panel::rgb(
        "albedo",
        albedo.slice_move(s![rows.clone(), cols.clone(), ..]),
    )];
    panels.extend(crate::gallery::normal_panels(
        nm.normals.slice(s![rows.clone(), cols.clone(), ..]),
        cfg.directx,
    ));
    panels.push(crate::gallery::Panel::viridis(
        &format!(
            "integrability SE (0 to {:.3})",
            2.0 * cfg.integrability_threshold
        ),
        crop(se, &rows, &cols),
        2.0 * cfg.integrability_threshold.max(1e-12),
    ));
    if let Some(surface) = surface {
        let mut shade = shaded_depth(surface.depth.view(), &cfg.integrate.camera);
        shade.zip_mut_with(&surface.depth, |v, d| {
            if !d.is_finite() {
                *v = f32::NAN;
            }
        });
        panels.push(crate::gallery::Panel::grey(
            &format!("depth, shaded ({})", cfg.integrate.method),
            crop(shade.view(), &rows, &cols),
        ));
    }
    if let Some(e) = error_map {
        panels.push(crate::gallery::Panel::viridis(
            &format!("angular error (0 to {ERROR_MAX:.0}°)"),
            crop(e, &rows, &cols),
            ERROR_MAX,
        ));
    }
    crate::gallery::write_overview(&dir.join("overview.png"), title, &panels, 4)
}

/// The vertices a mesh of `surface` would have.
pub(crate) fn mesh_pixels(surface: &Surface) -> usize {
    surface.depth.iter().filter(|v| v.is_finite()).count()
}

/// Meshes are written by default up to this many vertices (about 140 MB of
/// OBJ); above it only when `--outputs` names them.
pub const MESH_AUTO_LIMIT: usize = 1_000_000;

/// Which files `ps` and `integrate` write (`--outputs`, `--no-mesh`);
/// `summary.json` is always written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Outputs {
    /// `albedo.png`.
    pub albedo: bool,
    /// `normals.png`.
    pub normals_png: bool,
    /// `normals.exr`.
    pub normals_exr: bool,
    /// `integrability.png`.
    pub integrability: bool,
    /// `error.png`, the angular error against ground truth (datasets with it).
    pub error: bool,
    /// `overview.png`, the labelled panels of the results.
    pub overview: bool,
    /// `depth.exr`.
    pub depth_exr: bool,
    /// `depth.png`.
    pub depth_png: bool,
    /// `mesh.ply`, asked for.
    pub mesh_ply: bool,
    /// `mesh.obj`, asked for.
    pub mesh_obj: bool,
    /// Meshes by default: both written up to [`MESH_AUTO_LIMIT`] vertices.
    pub mesh_auto: bool,
}

impl Default for Outputs {
    fn default() -> Self {
        Outputs {
            albedo: true,
            normals_png: true,
            normals_exr: true,
            integrability: true,
            error: true,
            overview: true,
            depth_exr: true,
            depth_png: true,
            mesh_ply: false,
            mesh_obj: false,
            mesh_auto: true,
        }
    }
}

/// The names `--outputs` accepts.
pub const OUTPUT_NAMES: &str = "all, albedo, normals, normals-png, normals-exr, integrability, \
     error, overview, depth, depth-exr, depth-png, mesh, mesh-ply, mesh-obj";

/// The names `integrate --outputs` accepts (it writes the surface only).
pub const SURFACE_OUTPUT_NAMES: &str = "all, depth, depth-exr, depth-png, mesh, mesh-ply, mesh-obj";

impl Outputs {
    /// Whether any file other than the depth maps and meshes is asked for.
    fn image_outputs(&self) -> bool {
        self.albedo
            || self.normals_png
            || self.normals_exr
            || self.integrability
            || self.error
            || self.overview
    }

    /// Whether any file asked for needs the integrated depth.
    pub fn needs_depth(&self) -> bool {
        self.depth_exr
            || self.depth_png
            || self.mesh_ply
            || self.mesh_obj
            || self.mesh_auto
            || self.overview
    }

    /// `integrate --outputs LIST`: as [`Outputs::parse`], of the depth maps
    /// and meshes only (a name of another output of `ps` is refused rather
    /// than silently writing nothing).
    ///
    /// # Errors
    /// An unknown name, or one `integrate` cannot write.
    pub fn parse_surface(list: Option<&str>, no_mesh: bool) -> Result<Outputs> {
        // Each name through the one table of names: anything but `all`
        // that turns on a file other than the surface's is refused.
        for name in list
            .unwrap_or("")
            .split(',')
            .map(str::trim)
            .filter(|n| !n.is_empty())
        {
            let surface_only = match Outputs::parse(Some(name), false) {
                Ok(one) => name.eq_ignore_ascii_case("all") || !one.image_outputs(),
                Err(_) => false,
            };
            if !surface_only {
                bail!(
                    "--outputs: integrate writes the depth maps and the meshes only, not {name:?}; expected \
                     {SURFACE_OUTPUT_NAMES}"
                );
            }
        }
        let mut o = Outputs::parse(list, no_mesh)?;
        (
            o.albedo,
            o.normals_png,
            o.normals_exr,
            o.integrability,
            o.error,
            o.overview,
        ) = (false, false, false, false, false, false);
        Ok(o)
    }

    /// `--outputs LIST` (comma-separated names; `all` is the default set,
    /// meshes up to the size limit) and `--no-mesh`.
    ///
    /// # Errors
    /// An unknown name, naming it and the accepted ones.
    pub fn parse(list: Option<&str>, no_mesh: bool) -> Result<Outputs> {
        let mut o = Outputs::default();
        if let Some(list) = list {
            o = Outputs {
                albedo: false,
                normals_png: false,
                normals_exr: false,
                integrability: false,
                error: false,
                overview: false,
                depth_exr: false,
                depth_png: false,
                mesh_ply: false,
                mesh_obj: false,
                mesh_auto: false,
            };
            for name in list.split(',').map(str::trim).filter(|n| !n.is_empty()) {
                match name.to_ascii_lowercase().as_str() {
                    "all" => {
                        let (ply, obj) = (o.mesh_ply, o.mesh_obj);
                        o = Outputs {
                            mesh_ply: ply,
                            mesh_obj: obj,
                            ..Outputs::default()
                        };
                    }
                    "albedo" => o.albedo = true,
                    "normals" => (o.normals_png, o.normals_exr) = (true, true),
                    "normals-png" => o.normals_png = true,
                    "normals-exr" => o.normals_exr = true,
                    "integrability" => o.integrability = true,
                    "error" => o.error = true,
                    "overview" => o.overview = true,
                    "depth" => (o.depth_exr, o.depth_png) = (true, true),
                    "depth-exr" => o.depth_exr = true,
                    "depth-png" => o.depth_png = true,
                    "mesh" | "meshes" => (o.mesh_ply, o.mesh_obj) = (true, true),
                    "mesh-ply" | "ply" => o.mesh_ply = true,
                    "mesh-obj" | "obj" => o.mesh_obj = true,
                    other => {
                        bail!("--outputs: unknown output {other:?}; expected {OUTPUT_NAMES}")
                    }
                }
            }
            if o.mesh_ply || o.mesh_obj {
                o.mesh_auto = false;
            }
        }
        if no_mesh {
            if o.mesh_ply || o.mesh_obj {
                bail!("--no-mesh and --outputs naming a mesh contradict each other");
            }
            o.mesh_auto = false;
        }
        Ok(o)
    }

    /// `(ply, obj)` for a mesh of `pixels` vertices.
    fn meshes(&self, pixels: usize) -> (bool, bool) {
        let auto = self.mesh_auto && pixels <= MESH_AUTO_LIMIT;
        (self.mesh_ply || auto, self.mesh_obj || auto)
    }

    /// The files written, for `summary.json` (`pixels`: the mesh's
    /// vertices, if a surface was integrated).
    pub fn names(&self, pixels: Option<usize>) -> Vec<String> {
        let mut names: Vec<String> = [
            (self.albedo, "albedo.png"),
            (self.normals_png, "normals.png"),
            (self.normals_exr, "normals.exr"),
            (self.integrability, "integrability.png"),
        ]
        .iter()
        .filter(|(on, _)| *on)
        .map(|(_, n)| (*n).to_string())
        .collect();
        if let Some(p) = pixels {
            names.extend(self.surface_names(p));
        }
        names.push("summary.json".into());
        names
    }

    /// The surface files written for a mesh of `pixels` vertices.
    pub fn surface_names(&self, pixels: usize) -> Vec<String> {
        let (ply, obj) = self.meshes(pixels);
        [
            (self.depth_exr, "depth.exr"),
            (self.depth_png, "depth.png"),
            (ply, "mesh.ply"),
            (obj, "mesh.obj"),
        ]
        .iter()
        .filter(|(on, _)| *on)
        .map(|(_, n)| (*n).to_string())
        .collect()
    }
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

/// Bytes of the solve's full-frame outputs (normals, albedo, mask, lights
/// used, residual) for `h x w` and `ca` albedo channels.
fn output_bytes(h: usize, w: usize, ca: usize) -> u128 {
    (h * w) as u128 * (12 + 4 * ca as u128 + 1 + 2 + 4)
}

/// A bound on the integration's memory over the solved pixels: the DCT on
/// a full rectangle (a few float planes), the sparse factor otherwise
/// (measured: 300 MB for the 313 k pixels of a 612x512 frame).
fn integration_bytes(mask: &ndarray::Array2<bool>) -> u128 {
    let all = mask.len() as u128;
    let inside = mask.iter().filter(|&&m| m).count() as u128;
    if inside == all {
        all * 48
    } else {
        inside * 1000
    }
}

/// What the in-memory run needs: the stack at its stored precision (only
/// the mask's pixels if the dataset has one) and the outputs.
fn in_memory_bytes(meta: &photoform::io::Dataset, cfg: &PsConfig) -> u128 {
    let (n, h, w, c) = meta.images.dim();
    let sample = match meta.bits {
        8 => 1,
        16 => 2,
        _ => 4,
    } as u128;
    let pixels = match (&meta.mask, &cfg.mask) {
        (Some(m), MaskSource::DatasetOrAuto | MaskSource::DatasetOrNone | MaskSource::File(_)) => {
            m.iter().filter(|&&v| v).count()
        }
        _ => h * w,
    } as u128;
    n as u128 * pixels * c as u128 * sample + output_bytes(h, w, c)
}

/// Stages a dataset's images in bands that fit `budget` beside the outputs
/// and the images being decoded.
fn stage_bands(
    meta: &photoform::io::Dataset,
    dir: &Path,
    cfg: &PsConfig,
    budget: u64,
) -> Result<StagedStack> {
    if cfg.images.is_some()
        || cfg.spread.is_some()
        || cfg.reject.is_some()
        || cfg.estimate_intensities
    {
        bail!(
            "--max-memory: this stack does not fit in {} and is solved in bands, which does not \
             combine with --images, --spread, --reject or --estimate-intensities yet; give it more \
             memory or drop those flags",
            photoform::limits::human(budget as u128)
        );
    }
    let (n, h, w, c) = meta.images.dim();
    let threads = rayon::current_num_threads() as u128;
    let sample = match meta.bits {
        8 => 1,
        16 => 2,
        _ => 4,
    };
    // Each worker holds one file and its decoded image (and a copy without
    // alpha at worst); the automatic mask keeps two maxima planes.
    let decoded = (h * w * c * sample) as u128;
    let decoding = threads * (3 * decoded);
    let auto =
        matches!(cfg.mask, MaskSource::Auto | MaskSource::DatasetOrAuto) && meta.mask.is_none();
    let maxima = if auto { (h * w * 8) as u128 } else { 0 };
    // Ground truth stays loaded (12 bytes a pixel), and after the solve the
    // integrability check and the writers take about as much again.
    let truth = if meta.normals_gt.is_some() {
        (h * w * 12) as u128
    } else {
        0
    };
    // Staging (the decoding) ends before the solve allocates its outputs.
    let margin = (16u128 << 20).min(budget as u128 / 8);
    let fixed = output_bytes(h, w, c) + truth + maxima + margin;
    if decoding + maxima > budget as u128 {
        bail!(
            "--max-memory {}: too small to decode {} images of {}x{} on {} threads (about {})",
            photoform::limits::human(budget as u128),
            n,
            w,
            h,
            threads,
            photoform::limits::human(decoding + maxima)
        );
    }
    let after = output_bytes(h, w, c)
        + truth
        + (h * w * 16) as u128
        + (16u128 << 20).min(budget as u128 / 8);
    if after > budget as u128 {
        bail!(
            "--max-memory {}: too small for {}x{} images: the outputs, the integrability check \
             and the writers need about {}{}",
            photoform::limits::human(budget as u128),
            w,
            h,
            photoform::limits::human(after),
            if truth > 0 {
                " (with the ground truth)"
            } else {
                ""
            }
        );
    }
    let Some(room) = (budget as u128).checked_sub(fixed).filter(|&r| r > 0) else {
        bail!(
            "--max-memory {}: too small for {}x{} images: the outputs alone need {}",
            photoform::limits::human(budget as u128),
            w,
            h,
            photoform::limits::human(fixed)
        );
    };
    let rows = StagedStack::rows_per_band(room.min(u64::MAX as u128) as u64, n, w, c, meta.bits);
    let read = photoform::io::ReadOptions {
        srgb: cfg.load.srgb,
    };
    let mask = match (&cfg.mask, &meta.mask) {
        (MaskSource::None | MaskSource::Auto, _) => None,
        (_, m) => m.as_ref(),
    };
    Ok(StagedStack::stage(
        &meta.files,
        &read,
        mask,
        rows,
        dir,
        auto && mask.is_none(),
    )?)
}
