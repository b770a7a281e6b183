//! Helpers shared by the core's root tests.

/// The RMS of `estimate - truth` over the pairs after removing the mean
/// offset (integration is defined up to a constant).
#[allow(dead_code)]
pub fn rms_after_offset(pairs: &[(f64, f64)]) -> f64 {
    assert!(!pairs.is_empty());
    let off = pairs.iter().map(|(a, b)| b - a).sum::<f64>() / pairs.len() as f64;
    (pairs
        .iter()
        .map(|(a, b)| (a + off - b).powi(2))
        .sum::<f64>()
        / pairs.len() as f64)
        .sqrt()
}

/// The mean angular error (degrees) of `normals` against `truth` inside
/// `mask`.
#[allow(dead_code)]
pub fn mean_error(
    truth: &ndarray::Array3<f32>,
    normals: &ndarray::Array3<f32>,
    mask: &ndarray::Array2<bool>,
) -> f64 {
    use photoform::photometric::{angular_error, error_stats};
    let e = angular_error(normals.view(), truth.view(), Some(mask.view())).unwrap();
    error_stats(e.iter()).unwrap().mean
}
