//! The shape checks of the public entry points, in one place, so every
//! function names the same input the same way and agrees on what it needs.

use crate::error::{Error, Result};
use ndarray::{ArrayView2, ArrayView3};

/// A mask, if given, of the size `(h, w)` of `of` (`"the normals'"`).
///
/// # Errors
/// [`Error::Shape`] naming `mask` and both sizes.
pub fn mask(mask: Option<&ArrayView2<'_, bool>>, h: usize, w: usize, of: &str) -> Result<()> {
    if let Some(m) = mask
        && m.dim() != (h, w)
    {
        return Err(Error::shape(
            "mask",
            format!("{of} size ({h}, {w})"),
            format!("{:?}", m.shape()),
        ));
    }
    Ok(())
}

/// A non-empty `(h, w, 3)` array of vectors (normals); returns `(h, w)`.
///
/// # Errors
/// [`Error::Shape`] naming `what`.
pub fn vectors(a: &ArrayView3<'_, f32>, what: &str) -> Result<(usize, usize)> {
    three(a, what, "array")
}

/// A non-empty `(h, w, 3)` `kind` (`array`, `RGB image`).
fn three(a: &ArrayView3<'_, f32>, what: &str, kind: &str) -> Result<(usize, usize)> {
    let (h, w, c) = a.dim();
    if c != 3 {
        return Err(Error::shape(
            what,
            format!("an (h, w, 3) {kind}"),
            format!("{:?}", a.shape()),
        ));
    }
    if h == 0 || w == 0 {
        return Err(Error::shape(
            what,
            format!(
                "a non-empty (h, w, 3) {}",
                if kind == "array" { "array" } else { "image" }
            ),
            format!("{:?}", a.shape()),
        ));
    }
    Ok((h, w))
}

/// A non-empty `(h, w, 3)` RGB image; returns `(h, w)`.
///
/// # Errors
/// [`Error::Shape`] naming `what`.
pub fn rgb(a: &ArrayView3<'_, f32>, what: &str) -> Result<(usize, usize)> {
    three(a, what, "RGB image")
}

/// `b` of the same shape as `a` (named `of`).
///
/// # Errors
/// [`Error::Shape`] naming `what` and both shapes.
pub fn same_shape(a: &[usize], b: &[usize], what: &str, of: &str) -> Result<()> {
    if a != b {
        return Err(Error::shape(
            what,
            format!("{of} shape {a:?}"),
            format!("{b:?}"),
        ));
    }
    Ok(())
}
