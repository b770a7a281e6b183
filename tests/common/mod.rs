//! Helpers shared by the root tests.

/// The shared data folder: `PHOTOFORM_DATA`, default `../shared/data`
/// beside the project. When it is missing the tests fail if `CI` is set,
/// and are skipped with a message otherwise (`None`).
#[allow(dead_code)]
pub fn data_dir() -> Option<std::path::PathBuf> {
    let dir = std::env::var_os("PHOTOFORM_DATA")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| {
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data")
        });
    if dir.join("README.md").is_file() {
        return Some(dir);
    }
    assert!(
        std::env::var_os("CI").is_none(),
        "CI is set but the shared data folder {} is missing",
        dir.display()
    );
    eprintln!("skipping: shared data folder {} not found", dir.display());
    None
}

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
