//! Helpers shared by the core's root tests.

/// The RMS of `estimate - truth` over the pairs after removing the mean
/// offset (integration is defined up to a constant).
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
