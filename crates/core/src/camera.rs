//! The camera: orthographic (a pixel pitch) or pinhole intrinsics. Used by
//! the integrators, the mesh geometry and the readers of `K.txt`.

use crate::error::{Error, Result};
use std::path::Path;

/// Pinhole intrinsics in pixels (OpenCV convention: pixel centres at
/// integer coordinates, `u` = column, `v` = row).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    /// Focal length along x.
    pub fx: f64,
    /// Focal length along y.
    pub fy: f64,
    /// Principal point, column.
    pub cx: f64,
    /// Principal point, row.
    pub cy: f64,
}

impl Intrinsics {
    /// From a 3x3 camera matrix `K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`.
    ///
    /// # Errors
    /// [`Error::Parameter`] if `K` is not of that form.
    pub fn from_matrix(k: [[f64; 3]; 3]) -> Result<Self> {
        let ok = k[1][0] == 0.0 && k[2][0] == 0.0 && k[2][1] == 0.0 && (k[2][2] - 1.0).abs() < 1e-9;
        if !ok {
            return Err(Error::parameter(
                "K",
                format!("{k:?} is not a camera matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]]"),
            ));
        }
        let i = Intrinsics {
            fx: k[0][0],
            fy: k[1][1],
            cx: k[0][2],
            cy: k[1][2],
        };
        Camera::Perspective(i).check()?;
        Ok(i)
    }

    /// From the text of a `K.txt`: nine numbers, the 3x3 matrix row by row
    /// (any whitespace); `file` names it in errors.
    ///
    /// # Errors
    /// [`Error::Format`] naming the file for anything but nine numbers,
    /// [`Error::Parameter`] if they are not a camera matrix.
    pub fn from_text(text: &str, file: &Path) -> Result<Self> {
        let v: Vec<f64> = text
            .split_whitespace()
            .map(|x| {
                x.parse::<f64>().map_err(|_| {
                    Error::format(
                        file,
                        format!("{x:?} is not a number; expected a 3x3 matrix"),
                    )
                })
            })
            .collect::<Result<_>>()?;
        if v.len() != 9 {
            return Err(Error::format(
                file,
                format!("expected a 3x3 matrix (9 numbers), got {}", v.len()),
            ));
        }
        let k = [[v[0], v[1], v[2]], [v[3], v[4], v[5]], [v[6], v[7], v[8]]];
        Intrinsics::from_matrix(k).map_err(|e| Error::format(file, e.to_string()))
    }

    /// From `fx,fy,cx,cy` (comma-separated).
    ///
    /// # Errors
    /// [`Error::Parameter`] (named `intrinsics`) for anything but four
    /// numbers, or unusable ones.
    pub fn from_list(s: &str) -> Result<Self> {
        let bad = |why: String| Error::parameter("intrinsics", format!("{s:?}: {why}"));
        let v: Vec<f64> = s
            .split(',')
            .map(|x| x.trim().parse::<f64>())
            .collect::<std::result::Result<_, _>>()
            .map_err(|_| bad("expected four numbers fx,fy,cx,cy".into()))?;
        let [fx, fy, cx, cy] = v.as_slice() else {
            return Err(bad(format!(
                "expected four numbers fx,fy,cx,cy, got {}",
                v.len()
            )));
        };
        Intrinsics::from_matrix([[*fx, 0.0, *cx], [0.0, *fy, *cy], [0.0, 0.0, 1.0]])
    }
}

/// The camera model of an integration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Camera {
    /// Parallel projection; `pixel_pitch` is a pixel's size in depth units.
    Orthographic {
        /// Pixel size in depth units.
        pixel_pitch: f64,
    },
    /// Pinhole projection.
    Perspective(Intrinsics),
}

impl Default for Camera {
    fn default() -> Self {
        Camera::Orthographic { pixel_pitch: 1.0 }
    }
}

impl Camera {
    /// Checks the camera: a positive finite pitch, or positive finite focal
    /// lengths and a finite principal point.
    ///
    /// # Errors
    /// [`Error::Parameter`] naming the value.
    pub fn check(&self) -> Result<()> {
        match *self {
            Camera::Orthographic { pixel_pitch } => {
                if !(pixel_pitch > 0.0 && pixel_pitch.is_finite()) {
                    return Err(Error::parameter(
                        "pixel_pitch",
                        format!("{pixel_pitch} must be a positive number"),
                    ));
                }
            }
            Camera::Perspective(i) => {
                if !(i.fx > 0.0
                    && i.fy > 0.0
                    && i.fx.is_finite()
                    && i.fy.is_finite()
                    && i.cx.is_finite()
                    && i.cy.is_finite())
                {
                    return Err(Error::parameter(
                        "intrinsics",
                        format!(
                            "fx {} fy {} must be positive and cx {} cy {} finite",
                            i.fx, i.fy, i.cx, i.cy
                        ),
                    ));
                }
            }
        }
        Ok(())
    }
}
