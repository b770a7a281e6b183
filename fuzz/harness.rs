//! The fuzz harnesses: each feeds arbitrary bytes to one parser or loader
//! exactly as photoform calls it, and checks what an `Ok` promises. A panic,
//! an abort or a failed check is a finding. Shared by the `cargo fuzz`
//! targets (`fuzz_targets/`) and by the corpus replay in `tests/fuzz_corpus.rs`.

#![allow(dead_code)]

use photoform::io::{self, ReadOptions};
use std::path::Path;
use std::sync::Once;

/// Memory limit while fuzzing: a header may claim more, never allocate it;
/// low, so a small file cannot make the decoders work for seconds under
/// AddressSanitizer on an image the limit allows (a 675-byte JPEG of
/// 65287x242 pixels took over 20 s at 256 MiB).
const FUZZ_MEMORY: u64 = 64 << 20;

fn setup() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| photoform::limits::set_max_memory(Some(FUZZ_MEMORY)));
}

fn text(data: &[u8]) -> String {
    String::from_utf8_lossy(data).into_owned()
}

/// `lights.txt` of the generic layout.
pub fn lights_txt(data: &[u8]) {
    setup();
    if let Ok(g) = io::dataset::parse_lights_txt(&text(data), Path::new("lights.txt")) {
        assert_eq!(g.names.len(), g.lights.len());
        assert!(g.lights.len() >= 3);
        for d in g.lights.directions() {
            let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            assert!((n - 1.0).abs() < 1e-9, "not unit: {d:?}");
        }
        if let Some(e) = g.lights.intensities() {
            assert!(e.iter().flatten().all(|v| v.is_finite() && *v > 0.0));
        }
    }
}

/// DiLiGenT's `filenames.txt` and `light_*.txt` (the bytes split at the first NUL).
pub fn diligent_txt(data: &[u8]) {
    setup();
    let (a, b) = match data.iter().position(|&c| c == 0) {
        Some(i) => (&data[..i], &data[i + 1..]),
        None => (data, &data[..0]),
    };
    let names = io::dataset::parse_filenames(&text(a));
    assert!(names.iter().all(|n| !n.trim().is_empty()));
    if let Ok(rows) = io::dataset::parse_rows_of_three(&text(b), Path::new("light_directions.txt"))
    {
        assert!(
            rows.windows(2).all(|w| w[0].0 < w[1].0),
            "line numbers out of order"
        );
    }
}

/// `K.txt` (3x3 camera matrix) and `--intrinsics fx,fy,cx,cy`.
pub fn camera_txt(data: &[u8]) {
    setup();
    let t = text(data);
    for k in [
        photoform::camera::Intrinsics::from_text(&t, Path::new("K.txt")),
        photoform::camera::Intrinsics::from_list(&t),
    ]
    .into_iter()
    .flatten()
    {
        assert!(k.fx > 0.0 && k.fy > 0.0 && k.fx.is_finite() && k.fy.is_finite());
        assert!(k.cx.is_finite() && k.cy.is_finite());
    }
}

/// `illuminants.csv` of the generic constancy layout.
pub fn illuminants_csv(data: &[u8]) {
    setup();
    let dir = Path::new("set");
    if let Ok(items) =
        io::constancy_set::parse_illuminants_csv(&text(data), dir, Path::new("set/illuminants.csv"))
    {
        assert!(!items.is_empty());
        for it in items {
            assert!(it.truth.iter().all(|v| v.is_finite()));
            assert!(it.truth.iter().any(|v| *v != 0.0));
        }
    }
}

/// Layout detection and the light-in-the-name parsers (one name per line).
pub fn dataset_names(data: &[u8]) {
    setup();
    let names: Vec<String> = text(data).lines().map(String::from).collect();
    let _ = io::dataset::layout_of_names(&names);
    for n in &names {
        if let Some((x, y)) = io::dataset::exercise_light(n) {
            assert!(x.is_finite() && y.is_finite());
            let _ = io::dataset::exercise_object(n);
        }
        if let Some((a, e)) = io::dataset::yale_angles(n) {
            assert!(!a.is_nan() || !e.is_nan() || a.is_nan());
            let _ = io::dataset::yale_subject(n);
        }
    }
}

/// MATLAB level-5 MAT-files (DiLiGenT's `Normal_gt.mat`).
pub fn mat(data: &[u8]) {
    setup();
    if let Ok(vars) = io::mat::parse_mat(data) {
        for v in vars {
            let n = v.dims.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
            assert_eq!(n, Some(v.data.len()), "{:?}", v.dims);
            if let Some(last) = v.data.last() {
                let index: Vec<usize> = v.dims.iter().map(|d| d - 1).collect();
                let got = v.at(&index);
                assert!(got.to_bits() == last.to_bits() || (got.is_nan() && last.is_nan()));
            }
            let outside: Vec<usize> = v.dims.clone();
            assert!(v.at(&outside).is_nan() || v.dims.is_empty());
        }
    }
}

/// NumPy `.npy` files (the cc2018 colour-constancy set).
pub fn npy(data: &[u8]) {
    setup();
    if let Ok(a) = io::npy::parse_npy(data) {
        let n = a.shape().iter().try_fold(1usize, |a, &d| a.checked_mul(d));
        assert_eq!(n, Some(a.len()));
    }
}

/// FFCC model files (`.pfcc`): a file that loads writes back the same
/// bytes and estimates without a panic.
pub fn ffcc_model(data: &[u8]) {
    setup();
    use photoform::constancy::{EstimateOptions, ffcc::Model};
    if let Ok(m) = Model::from_bytes(data, Path::new("fuzz-input")) {
        let b = m.to_bytes();
        let back = Model::from_bytes(&b, Path::new("again")).expect("a model's own bytes load");
        assert!(back == m);
        let img = ndarray::Array3::from_shape_fn((8, 8, 3), |(r, c, k)| {
            0.1 + 0.01 * (r * 8 + c + k) as f32
        });
        let _ = m.estimate(img.view(), &EstimateOptions::default());
    }
}

/// An image file as `read_image` decodes it (format from the content).
fn decode(data: &[u8]) {
    setup();
    let path = Path::new("fuzz-input");
    for srgb in [false, true] {
        if let Ok(img) = io::decode_image(data, path, &ReadOptions { srgb }) {
            let (h, w, c) = img.data.dim();
            assert!(h > 0 && w > 0 && (c == 1 || c == 3), "{:?}", img.data.dim());
            assert!([8, 16, 32].contains(&img.bits), "bits {}", img.bits);
            if img.bits != 32 {
                assert!(img.data.iter().all(|v| (0.0..=1.0).contains(v)));
            }
            if srgb {
                break;
            }
        } else {
            break;
        }
    }
}

/// PGM / PPM (Yale B).
pub fn pgm(data: &[u8]) {
    decode(data);
}

/// PNG, 8- and 16-bit (every dataset).
pub fn png(data: &[u8]) {
    decode(data);
}

/// OpenEXR (float images, depth).
pub fn exr(data: &[u8]) {
    decode(data);
}

/// Any format the readers accept (PNG, JPEG, TIFF, PNM, EXR).
pub fn image(data: &[u8]) {
    decode(data);
}

/// A harness: bytes in, a panic on a finding.
pub type Harness = fn(&[u8]);

/// Every target by name, for the corpus replay.
pub const TARGETS: &[(&str, Harness)] = &[
    ("lights_txt", lights_txt),
    ("diligent_txt", diligent_txt),
    ("camera_txt", camera_txt),
    ("illuminants_csv", illuminants_csv),
    ("dataset_names", dataset_names),
    ("mat", mat),
    ("npy", npy),
    ("ffcc_model", ffcc_model),
    ("pgm", pgm),
    ("png", png),
    ("exr", exr),
    ("image", image),
];
