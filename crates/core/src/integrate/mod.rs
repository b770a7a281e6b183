//! Depth from gradients or normals.
//!
//! Every integrator takes gradients `p = ∂z/∂x`, `q = ∂z/∂y` (y towards the
//! image top, per pixel) or a normal map, an optional mask and a camera, and
//! returns a [`Surface`]:
//!
//! - **orthographic** (default): height `z` towards the camera, in pixel
//!   units times the pixel pitch, zero mean over the valid pixels;
//! - **perspective** (intrinsics `fx, fy, cx, cy`): depth `Z` along the
//!   optical axis (away from the camera), integrated as `log Z`, so defined
//!   up to a scale: normalised to a geometric mean of 1.
//!
//! | method | domain | paper |
//! |---|---|---|
//! | `column`, `row`, `average` | rectangle (gradients outside the mask = 0) | path sums |
//! | `frankot-chellappa` | rectangle, periodic | Frankot & Chellappa, PAMI 1988 |
//! | `poisson` | rectangle, Neumann boundary (DCT) | Simchony, Chellappa & Shao, PAMI 1990 |
//! | `masked` | any mask, free boundary, sparse Cholesky | least squares on one-sided differences |
//! | `discontinuity` | any mask, keeps depth jumps | Cao et al., "Bilateral Normal Integration", ECCV 2022 |

mod bilateral;
mod fourier;
mod gradients;
mod paths;
mod poisson;
mod sparse;
mod surface;
mod system;

pub use crate::camera::{Camera, Intrinsics};
pub use gradients::{
    DEFAULT_INTEGRABILITY_THRESHOLD, Integrability, MIN_NZ, gradients_from_normals, integrability,
};
pub(crate) use poisson::solve_edges;

use crate::error::{Error, Result};
pub use gradients::Gradients;
use ndarray::{Array2, ArrayView2, ArrayView3};
pub use surface::{Mesh, mesh_from_depth, normals_from_depth, point, shaded_depth};

/// How to integrate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[non_exhaustive]
pub enum Integration {
    /// Down the first column with `q`, then along every row with `p`.
    Column,
    /// Along the first row with `p`, then down every column with `q`.
    Row,
    /// The mean of `Column` and `Row`.
    #[default]
    Average,
    /// Projection onto integrable gradients in the Fourier domain (periodic
    /// boundary).
    FrankotChellappa,
    /// Least squares on the full rectangle with a Neumann boundary, solved by
    /// the discrete cosine transform.
    Poisson,
    /// Least squares on one-sided differences inside the mask (free
    /// boundary, any shape, every connected component separately), solved
    /// with a sparse Cholesky factorisation.
    Masked,
    /// [`Integration::Masked`] re-weighted to keep depth discontinuities
    /// (bilateral normal integration).
    Discontinuity,
}

named_enum!(Integration, "method", "integration method", {
    Column => "column" | "col",
    Row => "row",
    Average => "average" | "avg",
    FrankotChellappa => "frankot-chellappa" | "fc" | "fourier",
    Poisson => "poisson" | "dct",
    Masked => "masked" | "least-squares" | "ls",
    Discontinuity => "discontinuity" | "bilateral" | "bini",
});

impl Integration {
    /// Every method.
    pub const ALL: [Integration; 7] = [
        Integration::Column,
        Integration::Row,
        Integration::Average,
        Integration::FrankotChellappa,
        Integration::Poisson,
        Integration::Masked,
        Integration::Discontinuity,
    ];

    /// True for the methods that integrate only inside the mask.
    pub fn handles_masks(self) -> bool {
        matches!(self, Integration::Masked | Integration::Discontinuity)
    }
}

/// The default sharpness `k` of the discontinuity method's weights
/// `σ(k (r₋² - r₊²))` (Cao et al. use k = 2).
pub const DEFAULT_K: f64 = 2.0;

/// Options shared by the integrators.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IntegrateOptions {
    /// The method.
    pub method: Integration,
    /// Orthographic with a pixel pitch, or perspective.
    pub camera: Camera,
    /// Discontinuity method: sharpness of the weights (larger keeps more jumps).
    pub k: f64,
    /// Discontinuity method: most re-weighting steps.
    pub max_iterations: usize,
    /// Discontinuity method: stop when the energy changes by less than this fraction.
    pub tolerance: f64,
    /// Discontinuity method: relative residual of the inner conjugate
    /// gradient (warm-started, Jacobi-preconditioned) per step. Loose on
    /// purpose: an exact solve per step leads the iteration to worse minima.
    pub cg_tolerance: f64,
}

impl Default for IntegrateOptions {
    fn default() -> Self {
        IntegrateOptions {
            method: Integration::default(),
            camera: Camera::default(),
            k: DEFAULT_K,
            max_iterations: 150,
            tolerance: 1e-4,
            cg_tolerance: 1e-3,
        }
    }
}

impl IntegrateOptions {
    /// Orthographic options with `method` and a pixel pitch of 1.
    pub fn with_method(method: Integration) -> Self {
        IntegrateOptions {
            method,
            ..Default::default()
        }
    }

    /// Checks the options (the CLI checks them once before any dataset,
    /// [`depth_from_normals`] on every call): the camera, `k` positive and
    /// finite, the tolerances in range.
    ///
    /// # Errors
    /// [`Error::Parameter`] naming the option and value.
    pub fn check(&self) -> Result<()> {
        self.camera.check()?;
        if !(self.k > 0.0 && self.k.is_finite()) {
            return Err(Error::parameter(
                "k",
                format!("{}: expected a positive number", self.k),
            ));
        }
        if !(self.tolerance >= 0.0 && self.cg_tolerance > 0.0 && self.cg_tolerance < 1.0) {
            return Err(Error::parameter(
                "tolerance",
                format!(
                    "tolerance {} and cg_tolerance {} out of range",
                    self.tolerance, self.cg_tolerance
                ),
            ));
        }
        Ok(())
    }
}

/// An integrated surface.
#[derive(Debug, Clone)]
pub struct Surface {
    /// `(h, w)`: height (orthographic) or depth (perspective), NaN outside `mask`.
    pub depth: Array2<f32>,
    /// The pixels integrated.
    pub mask: Array2<bool>,
    /// Connected components integrated (each up to its own constant).
    pub components: usize,
    /// Re-weighting steps (discontinuity method), else 0.
    pub iterations: usize,
}

/// Integrates gradients (orthographic only: `p`, `q` per pixel; depth is
/// multiplied by the pixel pitch).
///
/// The mask (default: where both gradients are finite) selects the output
/// pixels; rectangle methods treat the gradients outside it as 0.
///
/// # Errors
/// [`Error::Shape`] for a mask of another size, [`Error::Empty`] if no pixel
/// is valid, [`Error::Parameter`] for a perspective camera or bad options.
///
/// # Examples
/// ```
/// use photoform::integrate::{depth_from_gradients, IntegrateOptions};
/// use photoform::integrate::Gradients;
/// use ndarray::Array2;
/// // z = 2 x: p = 2, q = 0.
/// let g = Gradients::new(Array2::from_elem((4, 5), 2.0), Array2::zeros((4, 5))).unwrap();
/// let z = depth_from_gradients(&g, None, &IntegrateOptions::default()).unwrap();
/// assert!((z[[1, 3]] - z[[1, 2]] - 2.0).abs() < 1e-5);
/// ```
pub fn depth_from_gradients(
    gradients: &Gradients,
    mask: Option<ArrayView2<'_, bool>>,
    opts: &IntegrateOptions,
) -> Result<Array2<f32>> {
    opts.check()?;
    let Camera::Orthographic { pixel_pitch } = opts.camera else {
        return Err(Error::parameter(
            "camera",
            "perspective integration needs normals (use depth_from_normals)",
        ));
    };
    if matches!(
        opts.method,
        Integration::Poisson | Integration::FrankotChellappa
    ) {
        // The rectangle solvers read the gradients directly: no per-pixel system.
        let (h, w) = gradients.dim();
        crate::check::mask(mask.as_ref(), h, w, "the gradients'")?;
        let valid = ndarray::Zip::indexed(&gradients.p)
            .and(&gradients.q)
            .par_map_collect(|(r, c), p, q| {
                p.is_finite() && q.is_finite() && mask.as_ref().is_none_or(|m| m[[r, c]])
            });
        if !valid.iter().any(|&v| v) {
            return Err(Error::Empty(
                "integrate: no valid pixel (the mask is empty, or every gradient is NaN)".into(),
            ));
        }
        if opts.method == Integration::Poisson {
            let z = poisson::poisson_dct_f32(gradients, &valid);
            return Ok(system::finish_scaled(&z, &valid, pixel_pitch as f32));
        }
        let mut z = fourier::frankot_chellappa(gradients, &valid);
        z.par_mapv_inplace(|v| v * pixel_pitch);
        return Ok(system::finish(&mut z, &valid, false));
    }
    let eq = system::Equations::from_gradients(gradients, mask, pixel_pitch)?;
    Ok(run(&eq, opts)?.depth)
}

/// Integrates a normal map `(h, w, 3)` (x right, y up, z towards the camera).
///
/// Pixels outside `mask`, with non-finite normals, or facing away from the
/// camera (`nz` below [`MIN_NZ`], or behind the viewing
/// ray in perspective) leave the mask and are NaN in the output.
///
/// # Errors
/// [`Error::Shape`] for inconsistent sizes, [`Error::Empty`] if no pixel is
/// valid, [`Error::Parameter`] for bad options.
pub fn depth_from_normals(
    normals: ArrayView3<'_, f32>,
    mask: Option<ArrayView2<'_, bool>>,
    opts: &IntegrateOptions,
) -> Result<Surface> {
    opts.check()?;
    let form = if opts.method == Integration::Discontinuity {
        system::Form::Normal
    } else {
        system::Form::Gradient
    };
    let eq = system::Equations::from_normals(normals, mask, &opts.camera, form)?;
    run(&eq, opts)
}

fn run(eq: &system::Equations, opts: &IntegrateOptions) -> Result<Surface> {
    let (mut z, components, iterations) = match opts.method {
        Integration::Column | Integration::Row | Integration::Average => {
            let g = eq.gradients();
            let z = match opts.method {
                Integration::Column => paths::column(&g, &eq.mask),
                Integration::Row => paths::row(&g, &eq.mask),
                _ => {
                    let mut a = paths::column(&g, &eq.mask);
                    let b = paths::row(&g, &eq.mask);
                    a.zip_mut_with(&b, |a, &b| *a = 0.5 * (*a + b));
                    a
                }
            };
            (z.mapv(f64::from), 1, 0)
        }
        Integration::FrankotChellappa => {
            (fourier::frankot_chellappa(&eq.gradients(), &eq.mask), 1, 0)
        }
        Integration::Poisson => (poisson::poisson_dct(&eq.gradients(), &eq.mask), 1, 0),
        // On the full rectangle the masked least squares is the Neumann
        // Poisson problem the DCT solves exactly, in O(h w) memory instead of
        // a sparse factor's fill-in (300 MB for 612x512).
        Integration::Masked if eq.mask.iter().all(|&m| m) => {
            (poisson::poisson_dct(&eq.gradients(), &eq.mask), 1, 0)
        }
        Integration::Masked => {
            let sys = eq.system()?;
            let (z, c) = sparse::masked_least_squares(&sys)?;
            (z, c, 0)
        }
        Integration::Discontinuity => {
            let sys = eq.system()?;
            let r = bilateral::bilateral(&sys, opts)?;
            (r.z, r.components, r.iterations)
        }
    };
    let depth = eq.finish(&mut z);
    Ok(Surface {
        depth,
        mask: eq.mask.clone(),
        components,
        iterations,
    })
}
