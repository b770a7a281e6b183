//! NumPy `.npy` files holding numeric arrays, read as float64 (the header
//! and the data by the `npyz` crate; the size checks and the conversion are
//! ours).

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

/// Parses `.npy` bytes (format versions 1-3; `f4`, `f8`, `u1`, `u2`,
/// `i4`, `i8` of either byte order; C or Fortran order) into float64, the
/// header read by `npyz`. A header that claims more values than the file
/// holds is refused before anything is allocated.
///
/// # Errors
/// A message for a malformed, truncated or unsupported file.
pub fn parse_npy(b: &[u8]) -> std::result::Result<ArrayD<f64>, String> {
    use npyz::{DType, TypeChar};
    // The header's own length first: npyz allocates what the file claims.
    if b.len() < 10 || &b[..6] != b"\x93NUMPY" {
        return Err("not a .npy file (bad magic)".into());
    }
    let (header_len, start) = match b[6] {
        1 => (u16::from_le_bytes([b[8], b[9]]) as usize, 10),
        2 | 3 if b.len() >= 12 => (u32::from_le_bytes([b[8], b[9], b[10], b[11]]) as usize, 12),
        v => return Err(format!("unsupported .npy version {v}")),
    };
    if header_len > b.len() - start {
        return Err(format!(
            "truncated .npy header: {header_len} bytes claimed, {} in the file",
            b.len() - start
        ));
    }
    let npy = npyz::NpyFile::new(b).map_err(|e| format!("not a .npy file: {e}"))?;
    let shape: Vec<usize> = npy
        .shape()
        .iter()
        .map(|&d| usize::try_from(d))
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| format!("shape {:?} overflows", npy.shape()))?;
    let count = shape
        .iter()
        .try_fold(1usize, |a, &d| a.checked_mul(d))
        .ok_or_else(|| format!("shape {shape:?} overflows"))?;
    let DType::Plain(ty) = npy.dtype() else {
        return Err("structured .npy arrays are not supported".into());
    };
    let size = ty.size_field() as usize;
    if count.checked_mul(size).is_none_or(|n| n > b.len()) {
        return Err(format!(
            "truncated .npy data: {} bytes for {count} values of {size} bytes",
            b.len()
        ));
    }
    crate::limits::check_memory("the .npy array", crate::limits::bytes_of(&[count], 8))
        .map_err(|e| e.to_string())?;
    let fortran = npy.order() == npyz::Order::Fortran;
    let read = |e: std::io::Error| format!("truncated or corrupt .npy data: {e}");
    // Each stored type as f64 (`as` is exact for every one but i64 > 2^53).
    macro_rules! read_as_f64 {
        ($t:ty) => {
            npy.into_vec::<$t>()
                .map_err(read)?
                .into_iter()
                .map(|v| v as f64)
                .collect()
        };
    }
    let values: Vec<f64> = match (ty.type_char(), size) {
        (TypeChar::Float, 4) => read_as_f64!(f32),
        (TypeChar::Float, 8) => read_as_f64!(f64),
        (TypeChar::Uint, 1) => read_as_f64!(u8),
        (TypeChar::Uint, 2) => read_as_f64!(u16),
        (TypeChar::Int, 4) => read_as_f64!(i32),
        (TypeChar::Int, 8) => read_as_f64!(i64),
        _ => return Err(format!("unsupported .npy dtype {ty}")),
    };
    if values.len() != count {
        return Err(format!(
            "truncated .npy data: {} values for {count}",
            values.len()
        ));
    }
    let dim = IxDyn(&shape);
    let arr = if fortran {
        ArrayD::from_shape_vec(dim.f(), values)
    } else {
        ArrayD::from_shape_vec(dim, values)
    };
    arr.map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn npy(descr: &str, shape: &str, fortran: bool, data: &[u8]) -> Vec<u8> {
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
