//! The clap tree: every command's arguments, as the user types them.
//! Each command turns its arguments into a validated core configuration
//! once, in `commands/`.

use clap::{Args as ClapArgs, Parser, Subcommand};
use photoform::integrate::DEFAULT_INTEGRABILITY_THRESHOLD;
use std::path::PathBuf;

/// photoform: image formation from the command line.
#[derive(Debug, Parser)]
#[command(name = "photoform", version, about, long_about = None)]
pub struct Args {
    /// Hide the progress bar.
    #[arg(long, short, global = true)]
    pub quiet: bool,
    /// Write into an output folder that holds files photoform did not write
    /// (they are kept; only files named like our outputs are replaced), or
    /// replace an existing output file.
    #[arg(long, global = true)]
    pub force: bool,
    /// Worker threads (default: `PHOTOFORM_NUM_THREADS`, else all cores).
    #[arg(long, short, global = true, value_name = "N")]
    pub jobs: Option<usize>,
    /// The command.
    #[command(subcommand)]
    pub command: Command,
}

/// Sub-commands. (Parsed once per run: the size of the largest variant
/// does not matter.)
#[derive(Debug, Subcommand)]
#[allow(clippy::large_enum_variant)]
pub enum Command {
    /// Photometric stereo on one or more datasets (batch).
    Ps(PsArgs),
    /// Score photometric-stereo methods on datasets with ground truth (the DiLiGenT table).
    Benchmark(BenchmarkArgs),
    /// Calibrate the lights from a mirror (chrome) sphere: a lights.txt for `ps --lights`.
    Calibrate(CalibrateArgs),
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
    /// The result folder's name in OUT, for one dataset (default: the
    /// dataset folder's name; -2, -3 ... for repeats).
    #[arg(long, value_name = "NAME")]
    pub name: Option<String>,
    /// Defaults of the other flags: `default` (masked integration) or
    /// `exercise` (the course's behaviour: least squares, average path
    /// integration, light z = 0.5, values as stored); flags given win.
    #[arg(long, default_value = "default")]
    pub preset: String,
    /// Solve method: least-squares, shadow-trick, threshold, trimmed, cauchy,
    /// l1, huber, tukey, low-rank or lobes (default: least-squares).
    #[arg(long, short)]
    pub method: Option<String>,
    /// Parameters of the robust methods and the grey clip.
    #[command(flatten)]
    pub robust: RobustArgs,
    /// Integration: masked (default), discontinuity, poisson,
    /// frankot-chellappa, average, column, row (`--preset exercise`: average).
    #[arg(long)]
    pub integrate: Option<String>,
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
    /// A lights file (`lights.txt` format, e.g. from `photoform calibrate`)
    /// for every dataset: its names are matched to each folder's images by
    /// name, or else by the number in the name (chrome.3.tga -> cat.3.tga).
    #[arg(long, value_name = "FILE")]
    pub lights: Option<PathBuf>,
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
    /// Files to write, comma-separated: all, albedo, normals, normals-png,
    /// normals-exr, integrability, error (with ground truth), overview,
    /// depth, depth-exr, depth-png, mesh, mesh-ply, mesh-obj (default: all;
    /// meshes up to 1,000,000 vertices).
    #[arg(long, value_name = "LIST")]
    pub outputs: Option<String>,
    /// Write no mesh.
    #[arg(long)]
    pub no_mesh: bool,
    /// Drop images before the solve: lights at or behind the surface plane
    /// (z <= 0) and images with too few lit pixels (see --min-lit-fraction);
    /// summary.json lists what was dropped.
    #[arg(long)]
    pub reject: bool,
    /// Solve with these images only: 0-based indices into the dataset's
    /// order (its lights file's, or the names' order), e.g. `0-9,12,20-29`.
    #[arg(long, value_name = "LIST")]
    pub images: Option<String>,
    /// Solve with N images whose lights cover the directions evenly
    /// (farthest-point sampling; among --images if given); the chosen images
    /// and directions are printed and listed in summary.json.
    #[arg(long, value_name = "N")]
    pub spread: Option<usize>,
    /// The object mask: `auto` (computed from the images and written as
    /// mask.png), `none`, or a FILE; default: the dataset's own, else `auto`
    /// (`--preset exercise`: else none).
    #[arg(long, value_name = "auto|none|FILE")]
    pub mask: Option<String>,
    /// Estimate the lights' relative intensities from the images (semi-calibrated
    /// photometric stereo; replaces any given intensities); written to
    /// summary.json and OUT/<name>/lights.txt.
    #[arg(long)]
    pub estimate_intensities: bool,
    /// A memory budget (bytes, or with K, M, G: powers of 1024): a stack
    /// that does not fit is staged in a temporary file in OUT and solved in
    /// bands of rows (the same results, bit for bit); depth is skipped, with
    /// a note, when integrating would not fit either.
    #[arg(long, value_name = "SIZE")]
    pub max_memory: Option<String>,
    /// With --reject: the smallest fraction of lit pixels (inside the mask) an image needs.
    #[arg(long, default_value_t = 0.01, value_name = "FRACTION")]
    pub min_lit_fraction: f64,
}

/// `photoform calibrate`.
#[derive(Debug, ClapArgs)]
pub struct CalibrateArgs {
    /// Folder of mirror-sphere images (one per light, in natural order:
    /// chrome.2.tga before chrome.10.tga) with the sphere's mask
    /// (mask.png or <name>.mask.<ext>).
    #[arg(value_name = "DIR")]
    pub dir: PathBuf,
    /// The lights file to write (generic lights.txt format).
    #[arg(long, short, value_name = "FILE")]
    pub output: PathBuf,
    /// The sphere's mask (default: found in DIR).
    #[arg(long, value_name = "FILE")]
    pub mask: Option<PathBuf>,
    /// Folder of a matte (Lambertian) target under the same lights, same
    /// order: relative intensities (mean 1) are written beside the directions.
    #[arg(long, value_name = "DIR")]
    pub matte: Option<PathBuf>,
    /// The matte target's mask (default: found in its folder).
    #[arg(long, value_name = "FILE")]
    pub matte_mask: Option<PathBuf>,
    /// The matte target: sphere (normals from its fitted outline) or plane (facing the camera).
    #[arg(long, default_value = "sphere")]
    pub matte_shape: String,
    /// Folder for the check pictures (default: <FILE stem>-calibration beside FILE).
    #[arg(long, value_name = "DIR")]
    pub pictures: Option<PathBuf>,
    /// Decode the images from sRGB to linear (matters for the matte intensities).
    #[arg(long)]
    pub srgb: bool,
}

/// `photoform benchmark`.
#[derive(Debug, ClapArgs)]
pub struct BenchmarkArgs {
    /// Dataset folders with ground-truth normals.
    #[arg(required = true, value_name = "DATASET")]
    pub datasets: Vec<PathBuf>,
    /// Output folder: benchmark.md, benchmark.json and <dataset>/<method>-error.png.
    #[arg(long, short, value_name = "DIR")]
    pub output: PathBuf,
    /// Methods: all, or names (repeat the flag or separate with commas).
    #[arg(long, short, default_value = "all", value_name = "NAME")]
    pub method: Vec<String>,
    /// Parameters of the robust methods and the grey clip.
    #[command(flatten)]
    pub robust: RobustArgs,
    /// Decode the images from sRGB to linear (default: values as stored).
    #[arg(long)]
    pub srgb: bool,
    /// Dataset layout: auto, generic, diligent, exercise, yale.
    #[arg(long, default_value = "auto")]
    pub layout: String,
    /// The top of the error pictures' colour scale, degrees.
    #[arg(long, default_value_t = 45.0, value_name = "DEG")]
    pub error_max: f32,
}

/// The robust methods' parameters and the grey clip, shared by `ps` and
/// `benchmark`.
#[derive(Debug, Clone, ClapArgs)]
pub struct RobustArgs {
    /// Clip the grey intensities (after the division by the light
    /// intensities) at this value, or `none`; `auto` clips DiLiGenT folders
    /// at 1 (the benchmark's official recipe) and nothing else.
    #[arg(long, default_value = "auto", value_name = "LEVEL")]
    pub clip: String,
    /// Robust methods: fraction of each pixel's darkest observations dropped
    /// (`lobes`: from its trimmed start only).
    #[arg(long, default_value_t = photoform::photometric::Robust::default().trim_dark, value_name = "FRACTION")]
    pub trim_dark: f32,
    /// `trimmed`, `lobes`: fraction of each pixel's brightest observations dropped.
    #[arg(long, default_value_t = photoform::photometric::Robust::default().trim_bright, value_name = "FRACTION")]
    pub trim_bright: f32,
    /// IRLS (`cauchy`, `l1`, `huber`, `tukey`): most reweighting steps per pixel.
    #[arg(long, default_value_t = photoform::photometric::Robust::default().max_iterations, value_name = "N")]
    pub max_iterations: usize,
    /// IRLS: a pixel has converged when |step| <= tolerance |g|.
    #[arg(long, default_value_t = photoform::photometric::Robust::default().tolerance)]
    pub tolerance: f32,
    /// `cauchy` (and the weights of `lobes`): the scale c in units of the
    /// pixel's robust residual scale.
    #[arg(long, default_value_t = photoform::photometric::Robust::default().cauchy_c, value_name = "C")]
    pub cauchy_c: f32,
    /// `huber`: the corner k in units of the pixel's robust residual scale.
    #[arg(long, default_value_t = photoform::photometric::Robust::default().huber_k, value_name = "K")]
    pub huber_k: f32,
    /// `tukey`: the cut-off c in units of the pixel's robust residual scale.
    #[arg(long, default_value_t = photoform::photometric::Robust::default().tukey_c, value_name = "C")]
    pub tukey_c: f32,
    /// `lobes`: extra starting normals on a cone around the trimmed solution.
    #[arg(long, default_value_t = photoform::photometric::Robust::default().lobe_starts, value_name = "N")]
    pub lobe_starts: usize,
    /// `lobes`: half-angle of that cone, radians.
    #[arg(long, default_value_t = photoform::photometric::Robust::default().lobe_spread, value_name = "RAD")]
    pub lobe_spread: f32,
    /// `lobes`: passes in which every pixel also restarts from its
    /// neighbours' normals (0: off).
    #[arg(long, default_value_t = photoform::photometric::Robust::default().lobe_propagate, value_name = "N")]
    pub lobe_propagate: usize,
    /// `lobes`: passes with the object's diffuse profile, one falloff of
    /// `n·l` shared by every pixel, fitted to the previous pass (0: off).
    #[arg(long, default_value_t = photoform::photometric::Robust::default().lobe_profile, value_name = "N")]
    pub lobe_profile: usize,
    /// `lobes`: fraction of each pixel's brightest observations left out
    /// of its trimmed start and its fit (`--trim-bright` is `trimmed`'s).
    #[arg(long, default_value_t = photoform::photometric::Robust::default().lobe_bright, value_name = "FRACTION")]
    pub lobe_bright: f32,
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
    /// Files to write, comma-separated: all, depth, depth-exr, depth-png,
    /// mesh, mesh-ply, mesh-obj (default: all, that is the depth maps and
    /// the meshes up to 1,000,000 vertices).
    #[arg(long, value_name = "LIST")]
    pub outputs: Option<String>,
    /// Write no mesh.
    #[arg(long)]
    pub no_mesh: bool,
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

/// `photoform constancy ...`.
#[derive(Debug, Subcommand)]
pub enum ConstancyCommand {
    /// Estimate each image's illuminant and print it (and write it as JSON with --json).
    Estimate(ConstancyEstimateArgs),
    /// Estimate each image's illuminant, print it, write the corrected image and a before/after picture.
    Correct(ConstancyCorrectArgs),
    /// Evaluate methods on datasets with ground truth (cc2018 or generic layout).
    Evaluate(ConstancyEvaluateArgs),
    /// Train an FFCC model on datasets with ground truth, optionally cross-validated (--folds).
    Train(ConstancyTrainArgs),
}

/// Method selection shared by the constancy commands.
#[derive(Debug, Clone, ClapArgs)]
pub struct ConstancyMethodArgs {
    /// grey-world, white-patch, shades-of-grey, general-grey-world,
    /// grey-edge-1, grey-edge-2, grey-pixel or ffcc; evaluate and estimate
    /// take a comma-separated list, and all (every learning-free method).
    #[arg(long, short, default_value = "grey-world")]
    pub method: String,
    /// ffcc: the model file (default: the built-in model, trained on the
    /// Gehler-Shi thumbnails).
    #[arg(long, value_name = "MODEL")]
    pub model: Option<PathBuf>,
    /// Minkowski norm p (default 6 where it applies).
    #[arg(long)]
    pub p: Option<f64>,
    /// Gaussian sigma in pixels (default 2 where it applies).
    #[arg(long)]
    pub sigma: Option<f64>,
    /// White-Patch: use this top percentile instead of the maximum;
    /// grey-pixel: the percent of pixels kept as grey (default 1).
    #[arg(long)]
    pub percentile: Option<f64>,
    /// The pixel rule and the decoding.
    #[command(flatten)]
    pub pixels: PixelArgs,
}

/// Which pixels constancy uses, and how images are decoded (estimation and training).
#[derive(Debug, Clone, ClapArgs)]
pub struct PixelArgs {
    /// Exclude pixels with any channel at or above this ([0, 1] units).
    #[arg(long, default_value_t = photoform::constancy::DEFAULT_SATURATION)]
    pub saturation: f32,
    /// Exclude pixels with every channel at or below this.
    #[arg(long, default_value_t = photoform::constancy::DEFAULT_BLACK)]
    pub black: f32,
    /// Decode sRGB to linear first (correct re-encodes its PNG outputs).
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

/// `photoform constancy estimate`.
#[derive(Debug, ClapArgs)]
pub struct ConstancyEstimateArgs {
    /// Images (or .npy arrays of shape (h, w, 3)).
    #[arg(required = true, value_name = "IMAGE")]
    pub images: Vec<PathBuf>,
    /// Method and its parameters.
    #[command(flatten)]
    pub method: ConstancyMethodArgs,
    /// Also write the estimates as JSON.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
}

/// `photoform constancy train`.
#[derive(Debug, ClapArgs)]
pub struct ConstancyTrainArgs {
    /// Dataset folders (cc2018 or generic layout), trained on together.
    #[arg(required = true, value_name = "DATASET")]
    pub datasets: Vec<PathBuf>,
    /// The model file to write.
    #[arg(long, short, value_name = "MODEL")]
    pub output: PathBuf,
    /// Cross-validate with this many folds first (0: none, or with
    /// --fold-file as many as the file holds) and print the statistics; the
    /// model written is trained on every image.
    #[arg(long, default_value_t = 0)]
    pub folds: usize,
    /// How images are dealt into folds, within each dataset: blocks (image
    /// i of n to fold floor(i k / n): consecutive shots stay together) or
    /// interleaved (i mod k).
    #[arg(long, default_value = "blocks")]
    pub fold_rule: String,
    /// Take the folds from a table instead (CSV: `name,fold` rows, or a
    /// header naming a `fold` column and a `file`, `name`, `image` or
    /// `filename` column), such as a dataset's published split;
    /// cross-validates over its folds (README: the matching rules).
    #[arg(long, value_name = "FILE", conflicts_with = "fold_rule")]
    pub fold_file: Option<PathBuf>,
    /// Write the cross-validation results (statistics, per-image estimates) as JSON.
    #[arg(long, value_name = "FILE")]
    pub report: Option<PathBuf>,
    /// Histogram cells per axis (a power of two).
    #[arg(long, default_value_t = 64)]
    pub bins: usize,
    /// Cell size in log-chroma units.
    #[arg(long, default_value_t = 1.0 / 32.0)]
    pub bin_size: f64,
    /// Total-variation weight of the filters.
    #[arg(long)]
    pub filter_tv: Option<f64>,
    /// L2 weight of the filters.
    #[arg(long)]
    pub filter_l2: Option<f64>,
    /// Total-variation weight of the bias map.
    #[arg(long)]
    pub bias_tv: Option<f64>,
    /// L2 weight of the bias map.
    #[arg(long)]
    pub bias_l2: Option<f64>,
    /// L-BFGS iterations on the convex surrogate, at most (default 400).
    #[arg(long)]
    pub convex_iterations: Option<u64>,
    /// L-BFGS iterations on the expected loss (0: convex only).
    #[arg(long)]
    pub iterations: Option<u64>,
    /// Total-variation weight of the gain map.
    #[arg(long)]
    pub gain_tv: Option<f64>,
    /// L2 weight of the gain map (towards 1).
    #[arg(long)]
    pub gain_l2: Option<f64>,
    /// L-BFGS iterations of the gain stage, at most (default 400; 0: no
    /// gain map).
    #[arg(long)]
    pub gain_iterations: Option<u64>,
    /// Images are box-averaged to about this size (longer side) first
    /// (default 64).
    #[arg(long)]
    pub working_size: Option<usize>,
    /// The pixel rule and the decoding.
    #[command(flatten)]
    pub pixels: PixelArgs,
}

/// `photoform constancy evaluate`.
#[derive(Debug, ClapArgs)]
pub struct ConstancyEvaluateArgs {
    /// Dataset folders; several are evaluated as one set (names prefixed by their folder).
    #[arg(required = true, value_name = "DATASET")]
    pub datasets: Vec<PathBuf>,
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
    /// files hold the integer form this command writes, or for linear,
    /// srgb and the skimage preset's HSV / HSL the float form in [0, 1]).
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
    /// Strength of a white Blinn-Phong specular lobe added to the Lambertian
    /// shading (0: Lambertian).
    #[arg(long, default_value_t = 0.0)]
    pub specular: f32,
    /// Exponent of the specular lobe.
    #[arg(long, default_value_t = 50.0)]
    pub shininess: f32,
}

/// `photoform demo`.
#[derive(Debug, ClapArgs)]
pub struct DemoArgs {
    /// Output folder.
    #[arg(long, short, default_value = "photoform-demo", value_name = "OUT")]
    pub output: PathBuf,
}
