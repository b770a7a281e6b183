//! Training: the convex surrogate, then the gain map on the same loss, then
//! (optionally) the expected loss, by L-BFGS in the whitened Fourier basis
//! of the regulariser.

use super::features::{self, histograms, log_chroma, rgb_of};
use super::{FEATURES, Fft2, Geometry, Model, ModelInfo, TrainingInfo, softmax, wrap};
use crate::constancy::{EstimateOptions, recovery_error};
use crate::error::{Error, Result};
use argmin::core::{CostFunction, Executor, Gradient, State};
use argmin::solver::linesearch::MoreThuenteLineSearch;
use argmin::solver::quasinewton::LBFGS;
use ndarray::ArrayView3;
use rayon::prelude::*;
use rustfft::num_complex::Complex64;
use serde::{Deserialize, Serialize};
use std::sync::Mutex;

/// Training options; every default is global (nothing is tuned per camera
/// or per image).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainOptions {
    /// Histogram cells per axis.
    pub bins: usize,
    /// Cell size in log-chroma units (`bins x bin_size` is the window).
    pub bin_size: f64,
    /// Total-variation weight of the filters.
    pub filter_tv: f64,
    /// L2 weight of the filters.
    pub filter_l2: f64,
    /// Total-variation weight of the bias map.
    pub bias_tv: f64,
    /// L2 weight of the bias map.
    pub bias_l2: f64,
    /// L-BFGS iterations on the convex surrogate.
    pub convex_iterations: u64,
    /// L-BFGS iterations on the expected loss (0: convex only).
    pub iterations: u64,
    /// Total-variation weight of the gain map (around 1). (Left out of a
    /// header at its default, so a version-1 header reads and writes back
    /// unchanged.)
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub gain_tv: f64,
    /// L2 weight of the gain map (around 1).
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub gain_l2: f64,
    /// L-BFGS iterations of the gain stage (0: no gain map, `G = 1`; a
    /// model header without this field was trained without one).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub gain_iterations: u64,
    /// Images are box-averaged to about this size first.
    pub working_size: usize,
    /// The pixel rule: saturation level.
    pub saturation: f32,
    /// The pixel rule: black level.
    pub black: f32,
}

impl Default for TrainOptions {
    fn default() -> Self {
        TrainOptions {
            bins: 64,
            bin_size: 1.0 / 32.0,
            filter_tv: 3e-5,
            filter_l2: 1e-8,
            bias_tv: 3e-3,
            bias_l2: 1e-8,
            convex_iterations: 400,
            iterations: 0,
            gain_tv: 1.0,
            gain_l2: 1.0,
            gain_iterations: 400,
            working_size: 64,
            saturation: crate::constancy::DEFAULT_SATURATION,
            black: crate::constancy::DEFAULT_BLACK,
        }
    }
}

impl TrainOptions {
    /// Checks ranges.
    ///
    /// # Errors
    /// [`Error::Parameter`] naming the option.
    pub fn check(&self) -> Result<()> {
        if !(8..=256).contains(&self.bins) || !self.bins.is_power_of_two() {
            return Err(Error::parameter(
                "bins",
                format!("{}: expected a power of two in 8..=256", self.bins),
            ));
        }
        if !(self.bin_size > 0.0 && self.bin_size <= 1.0) {
            return Err(Error::parameter(
                "bin_size",
                format!("{}: expected (0, 1]", self.bin_size),
            ));
        }
        for (name, v) in [
            ("filter_tv", self.filter_tv),
            ("bias_tv", self.bias_tv),
            ("gain_tv", self.gain_tv),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                return Err(Error::parameter(
                    name,
                    format!("{v}: expected a finite value >= 0"),
                ));
            }
        }
        for (name, v) in [
            ("filter_l2", self.filter_l2),
            ("bias_l2", self.bias_l2),
            ("gain_l2", self.gain_l2),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                return Err(Error::parameter(
                    name,
                    format!("{v}: expected a finite value > 0"),
                ));
            }
        }
        if self.convex_iterations == 0 || self.convex_iterations > 100_000 {
            return Err(Error::parameter(
                "convex_iterations",
                format!("{}: expected 1..=100000", self.convex_iterations),
            ));
        }
        for (name, v) in [
            ("iterations", self.iterations),
            ("gain_iterations", self.gain_iterations),
        ] {
            if v > 100_000 {
                return Err(Error::parameter(name, format!("{v}: expected 0..=100000")));
            }
        }
        if !(4..=4096).contains(&self.working_size) {
            return Err(Error::parameter(
                "working_size",
                format!("{}: expected 4..=4096", self.working_size),
            ));
        }
        EstimateOptions {
            saturation: self.saturation,
            black: self.black,
        }
        .check()
    }

    fn pixel_rule(&self) -> EstimateOptions {
        EstimateOptions {
            saturation: self.saturation,
            black: self.black,
        }
    }
}

fn one() -> f64 {
    1.0
}

fn is_one(v: &f64) -> bool {
    *v == 1.0
}

pub(super) fn is_zero(v: &u64) -> bool {
    *v == 0
}

/// One training image and its true illuminant (any scale).
#[derive(Debug, Clone, Copy)]
pub struct Sample<'a> {
    /// What names the image in errors (its file).
    pub name: &'a str,
    /// Linear RGB `(h, w, 3)`.
    pub image: ArrayView3<'a, f32>,
    /// The ground-truth illuminant.
    pub truth: [f64; 3],
}

/// The grid for a training set: the window `bins x bin_size` centred on the
/// middle of the training illuminants' chroma range.
fn geometry(truths: &[[f64; 2]], o: &TrainOptions) -> Result<Geometry> {
    let span = o.bins as f64 * o.bin_size;
    let mut origin = [0.0; 2];
    for a in 0..2 {
        let lo = truths.iter().map(|t| t[a]).fold(f64::INFINITY, f64::min);
        let hi = truths
            .iter()
            .map(|t| t[a])
            .fold(f64::NEG_INFINITY, f64::max);
        if hi - lo > span - 4.0 * o.bin_size {
            return Err(Error::parameter(
                "bin_size",
                format!(
                    "the training illuminants span {:.3} log-chroma units on {}, more than the {:.3} window \
                     of {} bins of {} (less a 4-bin margin): raise bins or bin_size",
                    hi - lo,
                    ["ln(g/r)", "ln(g/b)"][a],
                    span,
                    o.bins,
                    o.bin_size
                ),
            ));
        }
        // Cell-aligned, so the same truths give the same bits.
        origin[a] = ((lo + hi) / 2.0 - span / 2.0) / o.bin_size;
        origin[a] = origin[a].round() * o.bin_size;
    }
    Ok(Geometry {
        bins: o.bins,
        bin_size: o.bin_size,
        origin,
    })
}

/// The stage's per-image target.
#[derive(Clone, Copy, PartialEq)]
enum Stage {
    /// Cross-entropy against the truth's bilinear splat.
    Convex,
    /// `Σ P ℓ`, ℓ the angular error of each cell's illuminant.
    Expected,
}

/// A parameter vector with its objective and gradient.
type Evaluation = (Vec<f64>, f64, Vec<f64>);

/// One chunk's sums: loss, per-feature filter gradient spectra, bias
/// gradient, gain gradient.
type ChunkSums = (f64, Vec<Vec<Complex64>>, Vec<f64>, Vec<f64>);

struct Problem<'a> {
    n: usize,
    fft: &'a Fft2,
    /// Per image, per feature: the histogram's spectrum.
    spectra: &'a [Vec<Vec<Complex64>>],
    /// Per image: the soft target (convex) or the loss map (expected).
    targets: &'a [Vec<f64>],
    stage: Stage,
    /// The whitening spectra `K̂` of the filters and of the bias.
    kf: Vec<f64>,
    kb: Vec<f64>,
    /// The gain map's whitening spectrum (`G = 1 + K_G ⊛ V_G`).
    kg: Vec<f64>,
    cache: Mutex<Option<Evaluation>>,
}

/// Images per accumulation chunk: fixed, so the sums' order does not
/// depend on the thread count.
const CHUNK: usize = 8;

impl Problem<'_> {
    fn whitening(n: usize, tv: f64, l2: f64) -> Vec<f64> {
        let step = std::f64::consts::TAU / n as f64;
        let mut k = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                let d =
                    (2.0 - 2.0 * (step * i as f64).cos()) + (2.0 - 2.0 * (step * j as f64).cos());
                k[i * n + j] = 1.0 / (tv * d + l2).sqrt();
            }
        }
        k
    }

    /// `K ⊛ v` for a real map `v` and a whitening spectrum `k` (the same
    /// operator maps parameters to maps and gradients back: `K̂` is real
    /// and symmetric).
    fn whiten(&self, v: &[f64], k: &[f64]) -> Vec<f64> {
        let mut s = self.fft.of_real(v);
        s.iter_mut().zip(k).for_each(|(a, b)| *a *= b);
        self.fft.inverse(&mut s);
        s.iter().map(|a| a.re).collect()
    }

    /// The gain map `G = 1 + K_G ⊛ V_G` of parameters that hold `V_G`
    /// after the bias (all ones before the gain stage).
    fn gain(&self, x: &[f64]) -> Vec<f64> {
        let nn = self.n * self.n;
        let at = (FEATURES.len() + 1) * nn;
        if x.len() < at + nn {
            return vec![1.0; nn];
        }
        let mut g = self.whiten(&x[at..at + nn], &self.kg);
        g.iter_mut().for_each(|v| *v += 1.0);
        g
    }

    /// `F̂_c` and `B` of parameters `x = [V_0 | V_1 | V_B (| V_G)]`.
    fn maps(&self, x: &[f64]) -> (Vec<Vec<Complex64>>, Vec<f64>) {
        let nn = self.n * self.n;
        let nf = FEATURES.len();
        let fhat = (0..nf)
            .map(|c| {
                let mut s = self.fft.of_real(&x[c * nn..(c + 1) * nn]);
                s.iter_mut().zip(&self.kf).for_each(|(v, k)| *v *= k);
                s
            })
            .collect();
        (fhat, self.whiten(&x[nf * nn..(nf + 1) * nn], &self.kb))
    }

    fn evaluate(&self, x: &[f64]) -> (f64, Vec<f64>) {
        if let Ok(c) = self.cache.lock()
            && let Some((cx, f, g)) = c.as_ref()
            && cx.as_slice() == x
        {
            return (*f, g.clone());
        }
        let nn = self.n * self.n;
        let nf = FEATURES.len();
        let (fhat, bias) = self.maps(x);
        let gain = self.gain(x);
        let with_gain = x.len() > (nf + 1) * nn;
        let zero = Complex64::new(0.0, 0.0);
        let chunks: Vec<ChunkSums> = self
            .spectra
            .par_chunks(CHUNK)
            .zip(self.targets.par_chunks(CHUNK))
            .map(|(specs, targets)| {
                let mut loss = 0.0;
                let mut acc = vec![vec![zero; nn]; nf];
                let mut gb = vec![0.0; nn];
                let mut gg = vec![0.0; nn];
                let mut s = vec![zero; nn];
                let mut raw = vec![0.0; nn];
                for (spec, t) in specs.iter().zip(targets) {
                    s.iter_mut().for_each(|v| *v = zero);
                    for c in 0..nf {
                        for k in 0..nn {
                            s[k] += spec[c][k] * fhat[c][k];
                        }
                    }
                    self.fft.inverse(&mut s);
                    raw.iter_mut().zip(&s).for_each(|(r, a)| *r = a.re);
                    let sc: Vec<f64> = raw
                        .iter()
                        .zip(&bias)
                        .zip(&gain)
                        .map(|((a, b), g)| g * a + b)
                        .collect();
                    let p = softmax(&sc);
                    let g: Vec<f64> = match self.stage {
                        Stage::Convex => {
                            let m = sc.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                            let lse = m + sc.iter().map(|v| (v - m).exp()).sum::<f64>().ln();
                            loss += lse - sc.iter().zip(t).map(|(a, b)| a * b).sum::<f64>();
                            p.iter().zip(t).map(|(a, b)| a - b).collect()
                        }
                        Stage::Expected => {
                            let l: f64 = p.iter().zip(t).map(|(a, b)| a * b).sum();
                            loss += l;
                            p.iter().zip(t).map(|(a, b)| a * (b - l)).collect()
                        }
                    };
                    for k in 0..nn {
                        gb[k] += g[k];
                        gg[k] += g[k] * raw[k];
                        s[k] = Complex64::new(g[k] * gain[k], 0.0);
                    }
                    self.fft.forward(&mut s);
                    for c in 0..nf {
                        for k in 0..nn {
                            acc[c][k] += spec[c][k].conj() * s[k];
                        }
                    }
                }
                (loss, acc, gb, gg)
            })
            .collect();
        let inv_n = 1.0 / self.spectra.len() as f64;
        let mut loss = 0.0;
        let mut acc = vec![vec![zero; nn]; nf];
        let mut gb = vec![0.0; nn];
        let mut gg = vec![0.0; nn];
        for (l, a, b, q) in chunks {
            loss += l;
            for k in 0..nn {
                gg[k] += q[k];
            }
            for c in 0..nf {
                for k in 0..nn {
                    acc[c][k] += a[c][k];
                }
            }
            for k in 0..nn {
                gb[k] += b[k];
            }
        }
        let mut grad = vec![0.0; x.len()];
        for c in 0..nf {
            let mut a: Vec<Complex64> = acc[c].iter().zip(&self.kf).map(|(v, k)| v * k).collect();
            self.fft.inverse(&mut a);
            for k in 0..nn {
                grad[c * nn + k] = a[k].re * inv_n;
            }
        }
        let b = self.whiten(&gb, &self.kb);
        for k in 0..nn {
            grad[nf * nn + k] = b[k] * inv_n;
        }
        if with_gain {
            let q = self.whiten(&gg, &self.kg);
            for k in 0..nn {
                grad[(nf + 1) * nn + k] = q[k] * inv_n;
            }
        }
        let reg: f64 = x.iter().map(|v| v * v).sum();
        grad.iter_mut().zip(x).for_each(|(g, v)| *g += 2.0 * v);
        let f = loss * inv_n + reg;
        if let Ok(mut c) = self.cache.lock() {
            *c = Some((x.to_vec(), f, grad.clone()));
        }
        (f, grad)
    }
}

impl CostFunction for Problem<'_> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, p: &Vec<f64>) -> std::result::Result<f64, argmin::core::Error> {
        Ok(self.evaluate(p).0)
    }
}

impl Gradient for Problem<'_> {
    type Param = Vec<f64>;
    type Gradient = Vec<f64>;
    fn gradient(&self, p: &Vec<f64>) -> std::result::Result<Vec<f64>, argmin::core::Error> {
        Ok(self.evaluate(p).1)
    }
}

fn minimise(problem: Problem<'_>, x0: Vec<f64>, iterations: u64) -> Result<(Vec<f64>, f64, u64)> {
    let fail =
        |e: argmin::core::Error| Error::Empty(format!("ffcc training: the optimiser failed: {e}"));
    let ls = MoreThuenteLineSearch::new();
    let solver = LBFGS::new(ls, 10)
        .with_tolerance_grad(1e-9)
        .and_then(|s| s.with_tolerance_cost(1e-12))
        .map_err(fail)?;
    let start = x0.clone();
    let res = Executor::new(problem, solver)
        .configure(|s| s.param(x0).max_iters(iterations))
        .run()
        .map_err(fail)?;
    let st = res.state();
    let x = st.get_best_param().cloned().unwrap_or(start);
    Ok((x, st.get_best_cost(), st.get_iter()))
}

/// Trains a model on `samples`. `command` and `datasets` are recorded in
/// the model (the command should reproduce it, without its output path).
///
/// # Errors
/// [`Error::Parameter`] for bad options or illuminants outside the window;
/// [`Error::Empty`] for fewer than 2 images, or an image with no usable
/// pixel (naming its index).
pub fn train(
    samples: &[Sample<'_>],
    opts: &TrainOptions,
    command: &str,
    datasets: &[String],
) -> Result<Model> {
    opts.check()?;
    if samples.len() < 2 {
        return Err(Error::Empty(format!(
            "ffcc training needs at least 2 images, got {}",
            samples.len()
        )));
    }
    let truths: Vec<[f64; 2]> = samples
        .iter()
        .enumerate()
        .map(|(i, s)| {
            log_chroma(s.truth).ok_or_else(|| {
                Error::parameter(
                    "illuminant",
                    format!(
                        "image {} ({i}): {:?} must be positive in every channel",
                        s.name, s.truth
                    ),
                )
            })
        })
        .collect::<Result<_>>()?;
    let g = geometry(&truths, opts)?;
    let n = g.bins;
    let nn = n * n;
    let fft = Fft2::new(n);
    let rule = opts.pixel_rule();
    let spectra: Vec<Vec<Vec<Complex64>>> = samples
        .par_iter()
        .enumerate()
        .map(|(i, s)| {
            let h = histograms(s.image, &g, opts.working_size, &rule)
                .map_err(|e| Error::Empty(format!("training image {} ({i}): {e}", s.name)))?;
            Ok(h.iter().map(|x| fft.of_real(x)).collect())
        })
        .collect::<Result<_>>()?;
    let soft: Vec<Vec<f64>> = truths.iter().map(|t| features::point(&g, *t)).collect();
    let losses: Vec<Vec<f64>> = if opts.iterations > 0 {
        samples
            .par_iter()
            .zip(&truths)
            .map(|(s, t)| loss_map(&g, *t, s.truth))
            .collect()
    } else {
        Vec::new()
    };
    let problem = |stage, targets| Problem {
        n,
        fft: &fft,
        spectra: &spectra,
        targets,
        stage,
        kf: Problem::whitening(n, opts.filter_tv, opts.filter_l2),
        kb: Problem::whitening(n, opts.bias_tv, opts.bias_l2),
        kg: Problem::whitening(n, opts.gain_tv, opts.gain_l2),
        cache: Mutex::new(None),
    };
    let x0 = vec![0.0; (FEATURES.len() + 1) * nn];
    let (mut x, mut objective, it1) =
        minimise(problem(Stage::Convex, &soft), x0, opts.convex_iterations)?;
    let mut it_gain = 0;
    if opts.gain_iterations > 0 {
        // The gain map joins (from G = 1): the same convex loss, no longer
        // convex in (F, B, G) together, started from the convex optimum.
        x.extend(std::iter::repeat_n(0.0, nn));
        let (x2, f2, i2) = minimise(problem(Stage::Convex, &soft), x, opts.gain_iterations)?;
        x = x2;
        objective = f2;
        it_gain = i2;
    }
    let mut it2 = 0;
    if opts.iterations > 0 {
        let (x2, f2, i2) = minimise(problem(Stage::Expected, &losses), x, opts.iterations)?;
        x = x2;
        objective = f2;
        it2 = i2;
    }
    // Back from the whitened basis to the filters and the bias.
    let p = problem(Stage::Convex, &soft);
    let (fhat, bias) = p.maps(&x);
    let gain = p.gain(&x);
    let filters: Vec<Vec<f32>> = fhat
        .into_iter()
        .map(|mut s| {
            fft.inverse(&mut s);
            s.iter().map(|v| v.re as f32).collect()
        })
        .collect();
    let info = ModelInfo {
        format: "photoform-ffcc".into(),
        version: super::FORMAT_VERSION,
        geometry: g,
        features: FEATURES.iter().map(|s| s.to_string()).collect(),
        working_size: opts.working_size,
        training: TrainingInfo {
            command: command.to_string(),
            datasets: datasets.to_vec(),
            images: samples.len(),
            options: *opts,
            iterations: [it1, it2],
            gain_iterations: it_gain,
            objective,
        },
    };
    Model::new(
        info,
        filters,
        bias.iter().map(|&v| v as f32).collect(),
        gain.iter().map(|&v| v as f32).collect(),
    )
}

/// The angular error (degrees) of each cell's illuminant against the
/// truth, the cell unwrapped to its copy nearest the truth.
fn loss_map(g: &Geometry, t: [f64; 2], truth: [f64; 3]) -> Vec<f64> {
    let n = g.bins;
    let nf = n as f64;
    let a = [
        (t[0] - g.origin[0]) / g.bin_size,
        (t[1] - g.origin[1]) / g.bin_size,
    ];
    let mut l = vec![0.0; n * n];
    for i in 0..n {
        let u = t[0] + g.bin_size * wrap(i as f64 - a[0], nf);
        for j in 0..n {
            let v = t[1] + g.bin_size * wrap(j as f64 - a[1], nf);
            l[i * n + j] = recovery_error(rgb_of([u, v]), truth).unwrap_or(90.0);
        }
    }
    l
}

/// How images are dealt into cross-validation folds, within each dataset
/// (so every fold holds a share of every dataset).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum FoldRule {
    /// Image `i` of `n` goes to fold `floor(i k / n)`: contiguous blocks,
    /// so consecutive shots of one scene mostly share a fold (the
    /// conservative default).
    Blocks,
    /// Image `i` goes to fold `i mod k`.
    Interleaved,
}

named_enum!(FoldRule, "fold_rule", "fold rule", {
    Blocks => "blocks",
    Interleaved => "interleaved",
});

/// The fold of each image for `k`-fold cross-validation; `groups` gives
/// each image's dataset, images in their datasets' order.
pub fn folds(groups: &[usize], k: usize, rule: FoldRule) -> Vec<usize> {
    let mut count = std::collections::BTreeMap::<usize, usize>::new();
    for g in groups {
        *count.entry(*g).or_default() += 1;
    }
    let mut seen = std::collections::BTreeMap::<usize, usize>::new();
    groups
        .iter()
        .map(|g| {
            let i = seen.entry(*g).or_default();
            let f = match rule {
                FoldRule::Blocks => *i * k / count[g],
                FoldRule::Interleaved => *i % k,
            };
            *i += 1;
            f
        })
        .collect()
}

/// Folds given by a table (a "fold file"), such as a dataset's published
/// cross-validation split.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FoldTable {
    /// The fold of each image (`0..labels.len()`), in the images' order.
    pub fold_of: Vec<usize>,
    /// The table's label of each fold (numeric labels in numeric order,
    /// others in text order); only labels that some image falls in.
    pub labels: Vec<String>,
    /// Rows of the table that name no image (a split of a larger set).
    pub unused: usize,
}

/// Reads folds from `text` (the contents of the file `source`, named in
/// errors) for images whose file names without extension are `stems`.
///
/// The table's separator is the first row's: a comma, else a semicolon,
/// else a tab, else whitespace; fields may be double-quoted (without the
/// separator inside); blank lines and lines starting with `#` are skipped.
/// A first row holding a `fold` field is a header: the fold is that column
/// and the name the column headed `file`, `name`, `image` or `filename`
/// (any case), else the first other column, and every row has the header's
/// width. Without a header every row is `name,fold`. A row's name is taken
/// without folders and extension (`IMG_0281.tiff` is `IMG_0281`) and
/// matches the image of that stem, or else the image whose stem is
/// `<digits>_` and the name (the cc2018 layout's index prefix, as in
/// `96_IMG_0281`); a row may match one image only, and an image matched by
/// two rows (exactly and by the prefix rule) with different folds is
/// refused. Integer labels are one fold per value (`01` is `1`) and, when
/// every label is an integer, ordered by value; otherwise all are text, in
/// text order.
///
/// # Errors
/// [`Error::Format`] naming the file and the line for a malformed row, a
/// name given two different folds or a row matching several images; naming
/// the images the table leaves out (every image needs a fold); for a table
/// with no row, or when the images fall in fewer than two folds.
pub fn folds_from_table(text: &str, source: &std::path::Path, stems: &[&str]) -> Result<FoldTable> {
    let images: Vec<(&str, &str)> = stems.iter().map(|s| ("", *s)).collect();
    folds_from_table_in(text, source, &images)
}

/// [`folds_from_table`] for images of several datasets: `images` holds
/// each image's dataset (its folder's name) and stem. A row whose name has
/// folders, one of which is a dataset's name (the last such one counts),
/// matches that dataset's images only (`cc2018-5d/IMG_0281.tiff`); other
/// rows match the stem in any dataset, as in [`folds_from_table`]. So two
/// datasets holding one file name each get a row of their own. An image
/// reached by several rows (its dataset's and a bare one, exactly and by
/// the prefix rule) needs one fold from all of them.
///
/// # Errors
/// As [`folds_from_table`]; a bare row reaching images of several datasets
/// is refused with a hint to name the dataset.
pub fn folds_from_table_in(
    text: &str,
    source: &std::path::Path,
    images: &[(&str, &str)],
) -> Result<FoldTable> {
    use std::collections::{BTreeMap, BTreeSet, HashMap};
    let datasets: BTreeSet<&str> = images
        .iter()
        .map(|(d, _)| *d)
        .filter(|d| !d.is_empty())
        .collect();
    // An image as errors name it (with its dataset when there are several).
    let several = datasets.len() > 1;
    let shown = |(d, s): (&str, &str)| {
        if d.is_empty() || !several {
            s.to_string()
        } else {
            format!("{d}/{s}")
        }
    };
    let bad = |m: String| Error::format(source, m);
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    // One separator for the whole file, from its first row: a comma, else
    // a semicolon, else a tab, else runs of whitespace (so a `;` file's
    // decimal commas stay inside their fields).
    let first_row = text
        .lines()
        .map(str::trim)
        .find(|l| !l.is_empty() && !l.starts_with('#'))
        .unwrap_or("");
    let sep = [',', ';', '\t']
        .into_iter()
        .find(|c| first_row.contains(*c));
    let fields = |line: &str, at: usize| -> Result<Vec<String>> {
        let raw: Vec<&str> = match sep {
            Some(c) => line.split(c).collect(),
            None => line.split_whitespace().collect(),
        };
        raw.iter()
            .map(|f| {
                let f = f.trim();
                match f.strip_prefix('"') {
                    Some(rest) => rest
                        .strip_suffix('"')
                        .map(|v| v.trim().to_string())
                        .ok_or_else(|| {
                            bad(format!(
                                "line {at}: {line:?}: a quoted field holding the separator {}; expected fields without it",
                                sep.map_or("(whitespace)".to_string(), |c| format!("{c:?}"))
                            ))
                        }),
                    None => Ok(f.to_string()),
                }
            })
            .collect()
    };
    // One fold per integer value; other labels as written.
    let canonical = |l: &str| {
        l.parse::<i64>()
            .map_or_else(|_| l.to_string(), |v| v.to_string())
    };
    let mut rows = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'))
        .peekable();
    let (mut name_col, mut fold_col, mut width) = (0, 1, 2);
    let mut header = false;
    if let Some((line, first)) = rows.peek() {
        let head: Vec<String> = fields(first, *line)?
            .iter()
            .map(|f| f.to_lowercase())
            .collect();
        if let Some(f) = head.iter().position(|h| h == "fold") {
            fold_col = f;
            name_col = ["file", "name", "image", "filename"]
                .iter()
                .find_map(|n| head.iter().position(|h| h == n))
                .or_else(|| (0..head.len()).find(|c| *c != f))
                .ok_or_else(|| {
                    bad(format!(
                        "line {line}: the header names a fold column but no column of names (file, name, image or filename)"
                    ))
                })?;
            width = head.len();
            header = true;
            rows.next();
        }
    }
    // (dataset named by the row's folders, stem) -> (label, line)
    type Key = (Option<String>, String);
    let key_text = |(d, s): &Key| match d {
        Some(d) => format!("{d}/{s}"),
        None => s.clone(),
    };
    let mut table: HashMap<Key, (String, usize)> = HashMap::new();
    for (line, row) in rows {
        let f = fields(row, line)?;
        if f.len() != width {
            return Err(bad(format!(
                "line {line}: {row:?}: {} fields; expected {}",
                f.len(),
                if header {
                    format!("{width}, as the header has")
                } else {
                    "two, a name and a fold (or a header row naming a `fold` column)".to_string()
                }
            )));
        }
        let (name, label) = (&f[name_col], canonical(&f[fold_col]));
        let mut parts: Vec<&str> = name.split(['/', '\\']).collect();
        let base = parts.pop().unwrap_or(name);
        let stem = match base.rfind('.') {
            Some(i) if i > 0 => &base[..i],
            _ => base,
        };
        if stem.is_empty() || label.is_empty() {
            return Err(bad(format!("line {line}: {row:?}: an empty name or fold")));
        }
        let dataset = parts.iter().rev().find(|p| datasets.contains(**p));
        let key: Key = (dataset.map(|d| d.to_string()), stem.to_string());
        if let Some((was, at)) = table.get(&key) {
            if *was != label {
                return Err(bad(format!(
                    "line {line}: {} is in fold {label}, but line {at} put it in fold {was}",
                    key_text(&key)
                )));
            }
            continue;
        }
        table.insert(key, (label, line));
    }
    if table.is_empty() {
        return Err(bad(
            "no rows: expected `name,fold` rows (or a header naming a `fold` column)".into(),
        ));
    }
    let unprefixed = |s: &str| -> Option<String> {
        let (num, rest) = s.split_once('_')?;
        (!num.is_empty() && num.bytes().all(|b| b.is_ascii_digit())).then(|| rest.to_string())
    };
    let mut missing = Vec::new();
    let mut conflict = None;
    // row key -> the images it matched
    let mut matched: BTreeMap<&Key, Vec<(&str, &str)>> = BTreeMap::new();
    // Every row some image reached (the first of an image's rows is its
    // own; the others agree with it).
    let mut touched: BTreeSet<&Key> = BTreeSet::new();
    let found: Vec<Option<&String>> = images
        .iter()
        .map(|&(d, s)| {
            // The rows that reach this image: its dataset's, then bare, by
            // the stem, then by the prefix rule; they must agree.
            let u = unprefixed(s);
            let names = std::iter::once(s).chain(u.as_deref());
            let keys: Vec<Key> = names
                .flat_map(|n| {
                    let own = (!d.is_empty()).then(|| (Some(d.to_string()), n.to_string()));
                    own.into_iter().chain([(None, n.to_string())])
                })
                .collect();
            let hits: Vec<(&Key, &(String, usize))> =
                keys.iter().filter_map(|k| table.get_key_value(k)).collect();
            touched.extend(hits.iter().map(|(k, _)| *k));
            let Some(&(first, (label, la))) = hits.first() else {
                missing.push(shown((d, s)));
                return None;
            };
            if let Some((k, (b, lb))) = hits.iter().find(|(_, (b, _))| b != label) {
                let image = shown((d, s));
                let via = match key_text(first) {
                    t if t == image => String::new(),
                    t => format!(" ({t})"),
                };
                conflict.get_or_insert(format!(
                    "line {la} puts {image}{via} in fold {label}, line {lb} puts it ({}) in fold {b}",
                    key_text(k)
                ));
            }
            matched.entry(first).or_default().push((d, s));
            Some(label)
        })
        .collect();
    if let Some(c) = conflict {
        return Err(bad(c));
    }
    if let Some((k, images)) = matched.iter().find(|(_, v)| v.len() > 1) {
        let several = images.iter().any(|(d, _)| *d != images[0].0) && !images[0].0.is_empty();
        return Err(bad(format!(
            "line {}: {} matches {} images ({}): each image needs a row of its own{}",
            table[*k].1,
            key_text(k),
            images.len(),
            images
                .iter()
                .map(|i| shown(*i))
                .collect::<Vec<_>>()
                .join(", "),
            if several {
                format!(
                    " (name the dataset's folder before it, as {})",
                    shown(images[0])
                )
            } else {
                String::new()
            }
        )));
    }
    if !missing.is_empty() {
        let few: Vec<&str> = missing.iter().take(5).map(String::as_str).collect();
        return Err(bad(format!(
            "no fold for {} of the {} images: {}{} (a row's name, without folders and extension, matches the image of that file name without extension, or `<digits>_` and that name{})",
            missing.len(),
            images.len(),
            few.join(", "),
            if missing.len() > few.len() {
                ", ..."
            } else {
                ""
            },
            if several {
                "; a folder named as a dataset's keeps the row to that dataset"
            } else {
                ""
            }
        )));
    }
    let mut labels: Vec<String> = found
        .iter()
        .flatten()
        .map(|l| (*l).clone())
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect();
    if labels.iter().all(|l| l.parse::<i64>().is_ok()) {
        labels.sort_by_key(|l| l.parse::<i64>().unwrap_or(0));
    }
    if labels.len() < 2 {
        return Err(bad(format!(
            "every image is in fold {}: cross-validation needs at least two folds",
            labels.first().map_or("", String::as_str)
        )));
    }
    let index: BTreeMap<&str, usize> = labels
        .iter()
        .enumerate()
        .map(|(i, l)| (l.as_str(), i))
        .collect();
    Ok(FoldTable {
        fold_of: found
            .iter()
            .map(|l| index[l.expect("checked").as_str()])
            .collect(),
        unused: table.len() - touched.len(),
        labels,
    })
}

/// `k`-fold cross-validation: for each fold, trains on the others and
/// estimates its images. Returns the estimate of every sample (in order)
/// and the models' training iterations.
///
/// # Errors
/// As [`train`]; [`Error::Parameter`] for `k < 2` or a fold with no image.
pub fn cross_validate(
    samples: &[Sample<'_>],
    fold_of: &[usize],
    opts: &TrainOptions,
) -> Result<Vec<super::Estimate>> {
    let k = fold_of.iter().copied().max().map_or(0, |m| m + 1);
    if k < 2 || fold_of.len() != samples.len() {
        return Err(Error::parameter(
            "folds",
            format!("{k}: expected at least 2 folds, one entry per image"),
        ));
    }
    let mut out = vec![None; samples.len()];
    for f in 0..k {
        let train_set: Vec<Sample<'_>> = samples
            .iter()
            .zip(fold_of)
            .filter(|(_, g)| **g != f)
            .map(|(s, _)| *s)
            .collect();
        if train_set.len() == samples.len() {
            return Err(Error::parameter(
                "folds",
                format!("fold {f} holds no image"),
            ));
        }
        let model = train(&train_set, opts, "", &[])?;
        let rule = opts.pixel_rule();
        let est: Vec<(usize, super::Estimate)> = samples
            .par_iter()
            .enumerate()
            .filter(|(i, _)| fold_of[*i] == f)
            .map(|(i, s)| {
                Ok((
                    i,
                    model
                        .estimate(s.image, &rule)
                        .map_err(|e| Error::Empty(format!("image {} ({i}): {e}", s.name)))?,
                ))
            })
            .collect::<Result<_>>()?;
        for (i, e) in est {
            out[i] = Some(e);
        }
    }
    Ok(out
        .into_iter()
        .map(|e| e.expect("every image is in one fold"))
        .collect())
}
