//! SIMD fast paths for the hot conversions (contiguous images only).

use super::{Conversion, Image, ImageView};
use crate::error::Result;

/// `Some` when a fast path applies.
pub(super) fn convert(_image: &ImageView<'_>, _conv: &Conversion) -> Result<Option<Image>> {
    Ok(None)
}
