//! A reader for NumPy `.npy` files (format versions 1-3) holding numeric
//! arrays: little- or big-endian `f4`, `f8`, `u1`, `u2`, `i4`, `i8`, C or Fortran order.

use crate::error::{Error, Result};
use ndarray::{ArrayD, IxDyn, ShapeBuilder};
use std::path::Path;

/// Reads a `.npy` file as f64 (or f32 via `mapv`), in its shape.
///
/// # Errors
/// [`Error::Io`], or [`Error::Format`] naming the file for anything that is
/// not a plain numeric `.npy`.
pub fn read_npy(path: &Path) -> Result<ArrayD<f64>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    parse_npy(&bytes).map_err(|m| Error::format(path, m))
}

/// Parses `.npy` bytes (version 1-3, little- or big-endian numeric, C or
/// Fortran order) into float64.
///
/// # Errors
/// A message for a malformed or unsupported file.
pub fn parse_npy(b: &[u8]) -> std::result::Result<ArrayD<f64>, String> {
    parse_typed(b).map(|(a, _)| a)
}

/// Reads an image stored as a `.npy` array as linear f32, as the Python
/// module reads an array: float32 / float64 as they are, uint8 scaled by
/// 1/255 and uint16 by 1/65535 (as an 8- or 16-bit PNG).
///
/// # Errors
/// As [`read_npy`]; [`Error::Format`] for another integer dtype (its scale
/// is unknown).
pub fn read_npy_image(path: &Path) -> Result<ArrayD<f32>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let (a, kind) = parse_typed(&bytes).map_err(|m| Error::format(path, m))?;
    let scale = match kind {
        "f4" | "f8" => 1.0,
        "u1" => 1.0 / 255.0,
        "u2" => 1.0 / 65535.0,
        other => {
            return Err(Error::format(
                path,
                format!("an image of dtype {other:?}: expected float32, float64, uint8 or uint16"),
            ));
        }
    };
    Ok(a.mapv(|v| (v * scale) as f32))
}

/// [`parse_npy`] with the dtype's kind (`f4`, `f8`, `u1`, `u2`, `i4`, `i8`).
fn parse_typed(b: &[u8]) -> std::result::Result<(ArrayD<f64>, &'static str), String> {
    if b.len() < 10 || &b[..6] != b"\x93NUMPY" {
        return Err("not a .npy file (bad magic)".into());
    }
    let (header_len, start) = match b[6] {
        1 => (u16::from_le_bytes([b[8], b[9]]) as usize, 10),
        2 | 3 if b.len() >= 12 => (u32::from_le_bytes([b[8], b[9], b[10], b[11]]) as usize, 12),
        v => return Err(format!("unsupported .npy version {v}")),
    };
    let header = b
        .get(start..start + header_len)
        .ok_or("truncated .npy header")?;
    let header = String::from_utf8_lossy(header);
    let field = |key: &str| -> Option<String> {
        let i = header.find(&format!("'{key}'"))? + key.len() + 2;
        let rest = header[i..].trim_start().strip_prefix(':')?.trim_start();
        Some(rest.to_string())
    };
    let descr = field("descr").ok_or("no 'descr' in the .npy header")?;
    let descr = descr
        .strip_prefix('\'')
        .and_then(|d| d.split('\'').next())
        .ok_or("bad 'descr'")?
        .to_string();
    let fortran = field("fortran_order")
        .map(|f| f.starts_with("True"))
        .unwrap_or(false);
    let shape_txt = field("shape").ok_or("no 'shape' in the .npy header")?;
    let inner = shape_txt
        .strip_prefix('(')
        .and_then(|s| s.split(')').next())
        .ok_or("bad 'shape'")?;
    let shape: Vec<usize> = inner
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<usize>()
                .map_err(|_| format!("bad shape entry {s:?}"))
        })
        .collect::<std::result::Result<_, _>>()?;
    let count = shape
        .iter()
        .try_fold(1usize, |a, &d| a.checked_mul(d))
        .ok_or_else(|| format!("shape {shape:?} overflows"))?;
    let data = &b[start + header_len..];
    let (big, kind) = match descr.as_bytes().first() {
        Some(b'<') | Some(b'|') | Some(b'=') => (false, &descr[1..]),
        Some(b'>') => (true, &descr[1..]),
        _ => (false, descr.as_str()),
    };
    macro_rules! read {
        ($t:ty, $n:expr) => {{
            if count.checked_mul($n).is_none_or(|n| data.len() < n) {
                return Err(format!(
                    "truncated .npy data: {} bytes for {count} values",
                    data.len()
                ));
            }
            data.chunks_exact($n)
                .take(count)
                .map(|c| {
                    let mut a = [0u8; $n];
                    a.copy_from_slice(c);
                    (if big {
                        <$t>::from_be_bytes(a)
                    } else {
                        <$t>::from_le_bytes(a)
                    }) as f64
                })
                .collect::<Vec<f64>>()
        }};
    }
    // Each value becomes a float64: bounded by the data the file holds.
    crate::limits::check_memory("the .npy array", crate::limits::bytes_of(&[count], 8))
        .map_err(|e| e.to_string())?;
    let (values, kind) = match kind {
        "f4" => (read!(f32, 4), "f4"),
        "f8" => (read!(f64, 8), "f8"),
        "u1" => (read!(u8, 1), "u1"),
        "u2" => (read!(u16, 2), "u2"),
        "i4" => (read!(i32, 4), "i4"),
        "i8" => (read!(i64, 8), "i8"),
        other => return Err(format!("unsupported .npy dtype {other:?}")),
    };
    let dim = IxDyn(&shape);
    let arr = if fortran {
        ArrayD::from_shape_vec(dim.f(), values)
    } else {
        ArrayD::from_shape_vec(dim, values)
    };
    arr.map(|a| (a, kind)).map_err(|e| e.to_string())
}

/// A version-1 `.npy` file's bytes: a header of `descr`, `shape` (Python
/// syntax) and order, then `data` (for tests).
#[cfg(test)]
pub(crate) fn npy(descr: &str, shape: &str, fortran: bool, data: &[u8]) -> Vec<u8> {
    let mut h = format!(
        "{{'descr': '{descr}', 'fortran_order': {}, 'shape': {shape}, }}",
        if fortran { "True" } else { "False" }
    );
    while (10 + h.len() + 1) % 64 != 0 {
        h.push(' ');
    }
    h.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(h.len() as u16).to_le_bytes());
    out.extend_from_slice(h.as_bytes());
    out.extend_from_slice(data);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_f4_c_and_f8_fortran() {
        let vals: Vec<u8> = [1.0f32, 2.0, 3.0, 4.0, 5.0, f32::NAN]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let a = parse_npy(&npy("<f4", "(2, 3)", false, &vals)).unwrap();
        assert_eq!(a.shape(), &[2, 3]);
        assert_eq!(a[[1, 0]], 4.0);
        assert!(a[[1, 2]].is_nan());
        let vals: Vec<u8> = [1.0f64, 2.0, 3.0]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let b = parse_npy(&npy("<f8", "(3,)", false, &vals)).unwrap();
        assert_eq!(b.shape(), &[3]);
        let vals: Vec<u8> = [1.0f64, 2.0, 3.0, 4.0]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let f = parse_npy(&npy("<f8", "(2, 2)", true, &vals)).unwrap();
        assert_eq!(f[[0, 1]], 3.0);
    }

    #[test]
    fn integer_images_are_scaled_as_png_samples_are() -> Result<()> {
        let dir = tempfile::tempdir().map_err(|e| Error::io(Path::new("tempdir"), e))?;
        let write = |name: &str, descr: &str, data: &[u8]| -> Result<std::path::PathBuf> {
            let p = dir.path().join(name);
            std::fs::write(&p, npy(descr, "(1, 1, 3)", false, data))
                .map_err(|e| Error::io(&p, e))?;
            Ok(p)
        };
        let a = read_npy_image(&write("a.npy", "|u1", &[0, 51, 255])?)?;
        assert_eq!(a.iter().copied().collect::<Vec<_>>(), [0.0, 0.2, 1.0]);
        let b: Vec<u8> = [0u16, 13107, 65535]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let b = read_npy_image(&write("b.npy", "<u2", &b)?)?;
        assert_eq!(b.iter().copied().collect::<Vec<_>>(), [0.0, 0.2, 1.0]);
        let c: Vec<u8> = [0.5f32, 2.0, 7.0]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let c = read_npy_image(&write("c.npy", "<f4", &c)?)?;
        assert_eq!(c.iter().copied().collect::<Vec<_>>(), [0.5, 2.0, 7.0]);
        let d: Vec<u8> = [1i32, 2, 3].iter().flat_map(|v| v.to_le_bytes()).collect();
        let e = read_npy_image(&write("d.npy", "<i4", &d)?)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("d.npy") && e.contains("i4") && e.contains("uint16"),
            "{e}"
        );
        Ok(())
    }

    #[test]
    fn rejects_bad_files() {
        assert!(parse_npy(b"hello").is_err());
        let vals = [0u8; 4];
        assert!(
            parse_npy(&npy("<f4", "(2, 3)", false, &vals))
                .unwrap_err()
                .contains("truncated")
        );
        assert!(
            parse_npy(&npy("<c8", "(1,)", false, &[0u8; 8]))
                .unwrap_err()
                .contains("dtype")
        );
    }
}
