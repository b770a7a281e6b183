//! FFCC, Fast Fourier Color Constancy (Barron & Tsai, CVPR 2017), written
//! from the paper.
//!
//! An image is described by histograms (each pixel weighted by its
//! brightness `R + G + B`, so dark, noisy chroma counts little) of its
//! pixels' log-chroma
//! `(u, v) = (ln(g / r), ln(g / b))` and of its local absolute deviations'
//! ("edges"), on an `n x n` grid of `bin_size` that wraps around (a torus:
//! chroma outside the window aliases in). Each histogram `N_c` is convolved
//! with a learned filter `F_c` (in the Fourier domain, rustfft), the sum is
//! weighted cell by cell by a learned gain map `G` and a learned bias map
//! `B` is added (the paper's gain and bias maps, here without metadata),
//! and a softmax gives a distribution `P` over illuminant chroma:
//!
//! ```text
//! P = softmax( G ∘ Σ_c N_c ⊛ F_c + B )
//! ```
//!
//! The estimate is the mean of the bivariate von Mises distribution fitted
//! to `P` (its circular mean on each axis), and the fitted covariance is the
//! confidence: [`Estimate::uncertainty`] is one standard deviation along its
//! widest direction, in degrees. The window is centred on the training
//! illuminants' mean chroma, so the wrapped mean is read in that window.
//!
//! Training ([`train`]) minimises, over the training images, the convex
//! surrogate (cross-entropy of `P` against the true chroma's bilinear
//! splat) with `G = 1`, then the same loss with the gain map free
//! (`G = 1 + K_G ⊛ V_G`, regularised towards 1 like the others; no longer
//! convex, started from the convex optimum; `gain_iterations`, 0 for none),
//! and then, if asked (`iterations > 0`), the expected loss
//! (`Σ P · angular error` of each bin's illuminant against the truth),
//! plus total-variation and L2 regularisers on the filters and the bias.
//! (On the shared Gehler-Shi thumbnails the expected-loss stage lowers the
//! training error and raises the cross-validated one, so it is off by
//! default.) Both regularisers are diagonal in the
//! Fourier basis, so the problem is solved in the whitened basis where the
//! regulariser is `||V||²` (`F = K ⊛ V`, `K̂ = 1 / √(λ_tv |D̂|² + λ_l2)`), with
//! L-BFGS (argmin) and a More-Thuente line search. Everything is
//! deterministic: the same images and options give the same model bytes.
//!
//! Models are stored in a versioned, checksummed file ([`Model::to_bytes`],
//! [`Model::from_bytes`]; the layout is in the README). A default model
//! trained on the shared Gehler-Shi thumbnails is built in
//! ([`Model::builtin`]).

mod features;
mod format;
mod train;

pub use features::FEATURES;
pub use format::{FORMAT_VERSION, MAGIC};
pub use train::{
    FoldRule, FoldTable, Sample, TrainOptions, cross_validate, folds, folds_from_table,
    folds_from_table_in, train,
};

use crate::constancy::EstimateOptions;
use crate::error::{Error, Result};
use ndarray::ArrayView3;
use rustfft::num_complex::Complex64;
use rustfft::{Fft, FftPlanner};
use serde::{Deserialize, Serialize};
use std::sync::{Arc, OnceLock};

/// The histogram grid: `bins x bins` cells of `bin_size` log-chroma units,
/// cell `(i, j)` at `(u, v) = origin + bin_size (i, j)`; it wraps around.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Geometry {
    /// Cells per axis.
    pub bins: usize,
    /// Cell size in log-chroma units.
    pub bin_size: f64,
    /// `(u, v)` of cell `(0, 0)`.
    pub origin: [f64; 2],
}

/// What a model file says about itself (its JSON header).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelInfo {
    /// Always `photoform-ffcc`.
    pub format: String,
    /// The file format version ([`FORMAT_VERSION`]).
    pub version: u32,
    /// The histogram grid.
    pub geometry: Geometry,
    /// The features, one filter each ([`FEATURES`]).
    pub features: Vec<String>,
    /// Images are box-averaged to about this size (longer side) first.
    pub working_size: usize,
    /// How it was trained.
    pub training: TrainingInfo,
}

/// The training record inside a model file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainingInfo {
    /// The command that reproduces the model (without its output path).
    pub command: String,
    /// The datasets' folder names.
    pub datasets: Vec<String>,
    /// Training images.
    pub images: usize,
    /// The options.
    pub options: TrainOptions,
    /// L-BFGS iterations run in each stage (convex, expected loss).
    pub iterations: [u64; 2],
    /// L-BFGS iterations run in the gain stage (0 in models without a gain
    /// map, e.g. every version-1 file).
    #[serde(default, skip_serializing_if = "train::is_zero")]
    pub gain_iterations: u64,
    /// The final training objective.
    pub objective: f64,
}

/// An estimate of FFCC.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Estimate {
    /// The illuminant, unit RGB.
    pub rgb: [f64; 3],
    /// Its log-chroma `(ln(g / r), ln(g / b))`.
    pub uv: [f64; 2],
    /// The fitted von Mises covariance, log-chroma units squared.
    pub covariance: [[f64; 2]; 2],
    /// One standard deviation along the covariance's widest direction,
    /// as an angle in degrees: small means confident.
    pub uncertainty: f64,
}

/// A 2-D FFT of `n x n` row-major complex data (rows, then columns).
pub(crate) struct Fft2 {
    n: usize,
    forward: Arc<dyn Fft<f64>>,
    inverse: Arc<dyn Fft<f64>>,
}

impl std::fmt::Debug for Fft2 {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Fft2({0}x{0})", self.n)
    }
}

impl Fft2 {
    pub(crate) fn new(n: usize) -> Self {
        let mut p = FftPlanner::new();
        Fft2 {
            n,
            forward: p.plan_fft_forward(n),
            inverse: p.plan_fft_inverse(n),
        }
    }

    fn run(&self, data: &mut [Complex64], fft: &Arc<dyn Fft<f64>>) {
        let n = self.n;
        fft.process(data);
        transpose(data, n);
        fft.process(data);
        transpose(data, n);
    }

    /// Unnormalised forward transform.
    pub(crate) fn forward(&self, data: &mut [Complex64]) {
        self.run(data, &self.forward);
    }

    /// Inverse transform, divided by `n²`.
    pub(crate) fn inverse(&self, data: &mut [Complex64]) {
        self.run(data, &self.inverse);
        let s = 1.0 / (self.n * self.n) as f64;
        data.iter_mut().for_each(|v| *v *= s);
    }

    /// The forward transform of real data.
    pub(crate) fn of_real(&self, x: &[f64]) -> Vec<Complex64> {
        let mut d: Vec<Complex64> = x.iter().map(|&v| Complex64::new(v, 0.0)).collect();
        self.forward(&mut d);
        d
    }
}

fn transpose(d: &mut [Complex64], n: usize) {
    for i in 0..n {
        for j in i + 1..n {
            d.swap(i * n + j, j * n + i);
        }
    }
}

/// A trained FFCC model.
#[derive(Debug, Clone)]
pub struct Model {
    info: ModelInfo,
    /// One `bins²` filter per feature, then the bias, as stored.
    filters: Vec<Vec<f32>>,
    bias: Vec<f32>,
    /// The gain map (all ones in a version-1 model).
    gain: Vec<f32>,
    /// The filters' spectra, the bias and the gain in f64, for estimation.
    spectra: Vec<Vec<Complex64>>,
    bias64: Vec<f64>,
    gain64: Vec<f64>,
    fft: Arc<Fft2>,
}

impl PartialEq for Model {
    fn eq(&self, o: &Self) -> bool {
        self.info == o.info
            && self.filters == o.filters
            && self.bias == o.bias
            && self.gain == o.gain
    }
}

impl Model {
    /// A model from its parts (checked: sizes and finite values). A
    /// version-1 model has no gain map: `gain` must be all ones.
    ///
    /// # Errors
    /// [`Error::Parameter`] for inconsistent sizes or non-finite values.
    pub fn new(
        info: ModelInfo,
        filters: Vec<Vec<f32>>,
        bias: Vec<f32>,
        gain: Vec<f32>,
    ) -> Result<Self> {
        let g = info.geometry;
        // A window centred beyond ±50 in log-chroma is a colour no camera
        // records (e^50); a cell beyond 1 unit, a grid no training writes.
        let half = g.bins as f64 * g.bin_size / 2.0;
        let grid_ok = (4..=512).contains(&g.bins)
            && g.bins.is_power_of_two()
            && g.bin_size > 0.0
            && g.bin_size <= 1.0
            && g.origin.iter().all(|o| (o + half).abs() <= 50.0);
        if !grid_ok {
            return Err(Error::parameter(
                "model",
                format!(
                    "grid of {} bins of {} from origin {:?}: expected a power of two in 4..=512 bins of a size in (0, 1], \
                     its window centred within ±50",
                    g.bins, g.bin_size, g.origin
                ),
            ));
        }
        if !(4..=4096).contains(&info.working_size) {
            return Err(Error::parameter(
                "model",
                format!("working size {}: expected 4..=4096", info.working_size),
            ));
        }
        let nn = g.bins * g.bins;
        if filters.len() != info.features.len()
            || info.features.iter().zip(FEATURES).any(|(a, b)| a != b)
            || filters.len() != FEATURES.len()
        {
            return Err(Error::parameter(
                "model",
                format!(
                    "features {:?}: this version reads {FEATURES:?}",
                    info.features
                ),
            ));
        }
        if filters.iter().any(|f| f.len() != nn) || bias.len() != nn || gain.len() != nn {
            return Err(Error::parameter(
                "model",
                format!("filters, bias and gain must hold {nn} values each"),
            ));
        }
        if filters
            .iter()
            .flatten()
            .chain(&bias)
            .chain(&gain)
            .any(|v| !v.is_finite())
        {
            return Err(Error::parameter(
                "model",
                "a filter, the bias or the gain holds a value that is not finite",
            ));
        }
        if !(1..=FORMAT_VERSION).contains(&info.version)
            || (info.version == 1 && gain.iter().any(|&g| g != 1.0))
        {
            return Err(Error::parameter(
                "model",
                format!(
                    "version {}: expected 1 (no gain map) to {FORMAT_VERSION}",
                    info.version
                ),
            ));
        }
        let fft = Arc::new(Fft2::new(g.bins));
        let spectra = filters
            .iter()
            .map(|f| fft.of_real(&f.iter().map(|&v| v as f64).collect::<Vec<_>>()))
            .collect();
        let bias64 = bias.iter().map(|&v| v as f64).collect();
        let gain64 = gain.iter().map(|&v| v as f64).collect();
        Ok(Model {
            info,
            filters,
            bias,
            gain,
            spectra,
            bias64,
            gain64,
            fft,
        })
    }

    /// The header.
    pub fn info(&self) -> &ModelInfo {
        &self.info
    }

    /// The filters (one per feature, `bins x bins` row-major, `u` down the rows).
    pub fn filters(&self) -> &[Vec<f32>] {
        &self.filters
    }

    /// The bias map (`bins x bins`).
    pub fn bias(&self) -> &[f32] {
        &self.bias
    }

    /// The gain map (`bins x bins`; all ones in a version-1 model).
    pub fn gain(&self) -> &[f32] {
        &self.gain
    }

    /// The model built into photoform: trained on the 327 Gehler-Shi
    /// thumbnails of `cc2018-dev` and `cc2018-5d` (the command is in its
    /// [`TrainingInfo`] and the README).
    ///
    /// # Errors
    /// Only if the built-in bytes do not load (a packaging fault).
    pub fn builtin() -> Result<Arc<Model>> {
        static BUILTIN: OnceLock<std::result::Result<Arc<Model>, String>> = OnceLock::new();
        BUILTIN
            .get_or_init(|| {
                Model::from_bytes(BUILTIN_BYTES, std::path::Path::new("<built-in ffcc model>"))
                    .map(Arc::new)
                    .map_err(|e| e.to_string())
            })
            .clone()
            .map_err(Error::Empty)
    }

    /// Reads a model file.
    ///
    /// # Errors
    /// [`Error::Io`]; [`Error::Format`] naming the file for a foreign,
    /// newer, truncated or corrupt file.
    pub fn read(path: &std::path::Path) -> Result<Model> {
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        Model::from_bytes(&bytes, path)
    }

    /// Estimates the illuminant of a linear RGB image `(h, w, 3)`.
    ///
    /// # Errors
    /// [`Error::Shape`] for a non-RGB image; [`Error::Empty`] when no pixel
    /// is usable.
    pub fn estimate(&self, image: ArrayView3<'_, f32>, opts: &EstimateOptions) -> Result<Estimate> {
        crate::constancy::check_image(&image)?;
        opts.check()?;
        let g = self.info.geometry;
        let hist = features::histograms(image, &g, self.info.working_size, opts)?;
        let scores = self.scores(&hist);
        let p = softmax(&scores);
        Ok(readout(&p, &g))
    }

    /// `G ∘ Σ_c N_c ⊛ F_c + B`.
    fn scores(&self, hist: &[Vec<f64>]) -> Vec<f64> {
        let nn = self.bias64.len();
        let mut acc = vec![Complex64::new(0.0, 0.0); nn];
        for (h, f) in hist.iter().zip(&self.spectra) {
            let hs = self.fft.of_real(h);
            for k in 0..nn {
                acc[k] += hs[k] * f[k];
            }
        }
        self.fft.inverse(&mut acc);
        acc.iter()
            .zip(&self.bias64)
            .zip(&self.gain64)
            .map(|((a, b), g)| g * a.re + b)
            .collect()
    }
}

/// Built in at compile time; see [`Model::builtin`].
static BUILTIN_BYTES: &[u8] = include_bytes!("../../../models/ffcc-cc2018.pfcc");

/// Softmax, shifted by the maximum.
pub(crate) fn softmax(s: &[f64]) -> Vec<f64> {
    let m = s.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let mut p: Vec<f64> = s.iter().map(|&v| (v - m).exp()).collect();
    let z: f64 = p.iter().sum();
    p.iter_mut().for_each(|v| *v /= z);
    p
}

/// `x` wrapped into `[-n/2, n/2)`.
#[inline]
pub(crate) fn wrap(x: f64, n: f64) -> f64 {
    x - n * (x / n + 0.5).floor()
}

/// The circular means (in cells, `[0, n)`) of `p`'s two marginals.
pub(crate) fn circular_mean(p: &[f64], n: usize) -> [f64; 2] {
    let mut s = [[0.0f64; 2]; 2]; // [axis][sin, cos]
    let step = std::f64::consts::TAU / n as f64;
    let mut mu = vec![0.0; n];
    let mut mv = vec![0.0; n];
    for i in 0..n {
        for j in 0..n {
            let q = p[i * n + j];
            mu[i] += q;
            mv[j] += q;
        }
    }
    for k in 0..n {
        let (sn, cs) = (step * k as f64).sin_cos();
        s[0][0] += mu[k] * sn;
        s[0][1] += mu[k] * cs;
        s[1][0] += mv[k] * sn;
        s[1][1] += mv[k] * cs;
    }
    [0, 1].map(|a| (s[a][0].atan2(s[a][1]) / step).rem_euclid(n as f64))
}

/// The fitted von Mises: mean and covariance, turned into an estimate.
pub(crate) fn readout(p: &[f64], g: &Geometry) -> Estimate {
    let n = g.bins;
    let mu = circular_mean(p, n);
    let nf = n as f64;
    let mut c = [[0.0f64; 2]; 2];
    for i in 0..n {
        let du = wrap(i as f64 - mu[0], nf);
        for j in 0..n {
            let dv = wrap(j as f64 - mu[1], nf);
            let q = p[i * n + j];
            c[0][0] += q * du * du;
            c[0][1] += q * du * dv;
            c[1][1] += q * dv * dv;
        }
    }
    c[1][0] = c[0][1];
    let h2 = g.bin_size * g.bin_size;
    let cov = c.map(|r| r.map(|v| v * h2));
    let uv = [
        g.origin[0] + g.bin_size * mu[0],
        g.origin[1] + g.bin_size * mu[1],
    ];
    let rgb = features::rgb_of(uv);
    // The widest direction: the larger eigenvalue's eigenvector.
    let (a, b, d) = (cov[0][0], cov[0][1], cov[1][1]);
    let tr = a + d;
    let disc = ((a - d) * (a - d) / 4.0 + b * b).sqrt();
    let lmax = (tr / 2.0 + disc).max(0.0);
    let dir = if b.abs() > 1e-300 {
        let v = [lmax - d, b];
        let l = (v[0] * v[0] + v[1] * v[1]).sqrt();
        [v[0] / l, v[1] / l]
    } else if a >= d {
        [1.0, 0.0]
    } else {
        [0.0, 1.0]
    };
    let s = lmax.sqrt();
    let other = features::rgb_of([uv[0] + s * dir[0], uv[1] + s * dir[1]]);
    let uncertainty = crate::constancy::recovery_error(rgb, other).unwrap_or(f64::NAN);
    Estimate {
        rgb,
        uv,
        covariance: cov,
        uncertainty,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fft_round_trip_and_convolution() {
        let n = 8;
        let f = Fft2::new(n);
        let x: Vec<f64> = (0..n * n).map(|k| ((k * 37) % 11) as f64 - 5.0).collect();
        let y: Vec<f64> = (0..n * n).map(|k| ((k * 13) % 7) as f64).collect();
        let mut d = f.of_real(&x);
        f.inverse(&mut d);
        for (a, b) in d.iter().zip(&x) {
            assert!((a.re - b).abs() < 1e-9 && a.im.abs() < 1e-9);
        }
        // Circular convolution through the FFT equals the direct sum.
        let (xs, ys) = (f.of_real(&x), f.of_real(&y));
        let mut z: Vec<Complex64> = xs.iter().zip(&ys).map(|(a, b)| a * b).collect();
        f.inverse(&mut z);
        for i in 0..n {
            for j in 0..n {
                let mut want = 0.0;
                for a in 0..n {
                    for b in 0..n {
                        want += x[a * n + b] * y[((i + n - a) % n) * n + (j + n - b) % n];
                    }
                }
                assert!((z[i * n + j].re - want).abs() < 1e-8);
            }
        }
    }

    #[test]
    fn von_mises_mean_reads_a_wrapped_peak() {
        let g = Geometry {
            bins: 16,
            bin_size: 0.1,
            origin: [-0.8, -0.8],
        };
        // A peak split across the wrap: cells 15 and 0 on u, 3 and 4 on v.
        let mut p = vec![0.0; 256];
        p[15 * 16 + 3] = 0.25;
        p[15 * 16 + 4] = 0.25;
        p[3] = 0.25;
        p[4] = 0.25;
        let e = readout(&p, &g);
        let mu_u = (e.uv[0] - g.origin[0]) / g.bin_size;
        assert!((wrap(mu_u - 15.5, 16.0)).abs() < 1e-9, "{mu_u}");
        assert!(((e.uv[1] - g.origin[1]) / g.bin_size - 3.5).abs() < 1e-9);
        assert!(e.covariance[0][0] > 0.0 && e.uncertainty > 0.0);
        assert!(
            (e.covariance[0][0] - 0.25 * 0.01).abs() < 1e-12,
            "{:?}",
            e.covariance
        );
    }
}
