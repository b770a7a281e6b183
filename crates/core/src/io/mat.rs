//! A small reader for MATLAB level-5 MAT-files (numeric arrays only).
//!
//! Format (MathWorks, "MAT-File Format", level 5): a 128-byte header (text,
//! subsystem offset, version 0x0100, endian indicator `IM` / `MI`), then data
//! elements, each an 8-byte tag (type, byte count) or a 4-byte "small
//! element" tag, padded to 8 bytes. `miCOMPRESSED` (15) elements hold a
//! zlib stream of one element; `miMATRIX` (14) elements hold array flags,
//! dimensions, name and the real part, stored column-major.

use crate::error::{Error, Result};
use std::io::Read;
use std::path::Path;

const MI_INT8: u32 = 1;
const MI_UINT8: u32 = 2;
const MI_INT16: u32 = 3;
const MI_UINT16: u32 = 4;
const MI_INT32: u32 = 5;
const MI_UINT32: u32 = 6;
const MI_SINGLE: u32 = 7;
const MI_DOUBLE: u32 = 9;
const MI_INT64: u32 = 12;
const MI_UINT64: u32 = 13;
const MI_MATRIX: u32 = 14;
const MI_COMPRESSED: u32 = 15;

/// Numeric array classes (mxDOUBLE_CLASS .. mxUINT64_CLASS).
const NUMERIC_CLASSES: std::ops::RangeInclusive<u8> = 6..=15;

/// A numeric MATLAB array.
#[derive(Debug, Clone, PartialEq)]
pub struct MatArray {
    /// The variable name.
    pub name: String,
    /// Dimensions as MATLAB reports them (rows, columns, ...).
    pub dims: Vec<usize>,
    /// Values in column-major (MATLAB) order, as f64.
    pub data: Vec<f64>,
}

impl MatArray {
    /// The value at a MATLAB subscript (0-based), column-major; NaN outside
    /// the array.
    pub fn at(&self, index: &[usize]) -> f64 {
        let mut offset = 0;
        let mut stride = 1;
        for (i, &d) in index.iter().zip(&self.dims) {
            if *i >= d {
                return f64::NAN;
            }
            offset += i * stride;
            stride *= d;
        }
        self.data.get(offset).copied().unwrap_or(f64::NAN)
    }
}

/// Reads every numeric array of a MAT-file (others are skipped).
///
/// # Errors
/// [`Error::Io`] if unreadable; [`Error::Format`] naming the file if it is
/// not a level-5 MAT-file or is truncated or corrupt.
pub fn read_mat(path: &Path) -> Result<Vec<MatArray>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    parse_mat(&bytes).map_err(|m| Error::format(path, m))
}

/// Reads the numeric variable `name` from a MAT-file.
///
/// # Errors
/// As [`read_mat`], and [`Error::Format`] if there is no such variable.
pub fn read_mat_variable(path: &Path, name: &str) -> Result<MatArray> {
    let vars = read_mat(path)?;
    let names: Vec<String> = vars.iter().map(|v| v.name.clone()).collect();
    vars.into_iter().find(|v| v.name == name).ok_or_else(|| {
        Error::format(
            path,
            format!("no numeric variable {name:?} (found {names:?})"),
        )
    })
}

/// Parses MAT-file bytes.
pub fn parse_mat(bytes: &[u8]) -> std::result::Result<Vec<MatArray>, String> {
    if bytes.len() < 128 {
        return Err("not a MAT-file: shorter than the 128-byte header".into());
    }
    let big = match &bytes[126..128] {
        b"IM" => false,
        b"MI" => true,
        _ => return Err("not a level-5 MAT-file (no endian indicator at byte 126)".into()),
    };
    let mut out = Vec::new();
    let mut r = Cursor {
        b: bytes,
        pos: 128,
        big,
    };
    while r.pos < bytes.len() {
        let (ty, data) = r.element()?;
        match ty {
            MI_MATRIX => {
                if let Some(a) = parse_matrix(data, big)? {
                    out.push(a);
                }
            }
            MI_COMPRESSED => {
                // Inflated at most to the memory limit: a small element that
                // claims gigabytes (a zip bomb) is an error, not an allocation.
                let limit = crate::limits::max_memory();
                let mut inflated = Vec::new();
                flate2::read::ZlibDecoder::new(data)
                    .take(limit.saturating_add(1))
                    .read_to_end(&mut inflated)
                    .map_err(|e| format!("corrupt compressed element: {e}"))?;
                if inflated.len() as u64 > limit {
                    return Err(format!(
                        "a compressed element inflates to more than the memory limit of {}",
                        crate::limits::human(limit as u128)
                    ));
                }
                let mut inner = Cursor {
                    b: &inflated,
                    pos: 0,
                    big,
                };
                let (ity, idata) = inner.element()?;
                if ity == MI_MATRIX
                    && let Some(a) = parse_matrix(idata, big)?
                {
                    out.push(a);
                }
            }
            _ => {}
        }
    }
    Ok(out)
}

struct Cursor<'a> {
    b: &'a [u8],
    pos: usize,
    big: bool,
}

impl<'a> Cursor<'a> {
    fn u32_at(&self, at: usize) -> std::result::Result<u32, String> {
        let s = self
            .b
            .get(at..at + 4)
            .ok_or_else(|| format!("truncated at byte {at}"))?;
        let a = [s[0], s[1], s[2], s[3]];
        Ok(if self.big {
            u32::from_be_bytes(a)
        } else {
            u32::from_le_bytes(a)
        })
    }

    /// The next element: (type, data), advancing past its padding.
    fn element(&mut self) -> std::result::Result<(u32, &'a [u8]), String> {
        let first = self.u32_at(self.pos)?;
        // Small data element: byte count in the upper 16 bits, data in the next 4 bytes.
        let (ty, n, start, small) = if first >> 16 != 0 {
            let n = (first >> 16) as usize;
            if n > 4 {
                return Err(format!("bad small element size {n} at byte {}", self.pos));
            }
            (first & 0xffff, n, self.pos + 4, true)
        } else {
            let n = self.u32_at(self.pos + 4)? as usize;
            (first, n, self.pos + 8, false)
        };
        let data = self
            .b
            .get(start..start + n)
            .ok_or_else(|| format!("element at byte {} runs past the end of the data", self.pos))?;
        let next = if small {
            self.pos + 8
        } else if ty == MI_COMPRESSED {
            // Compressed elements are not padded.
            start + n
        } else {
            start + n.div_ceil(8) * 8
        };
        self.pos = next.min(self.b.len());
        Ok((ty, data))
    }
}

fn numbers(ty: u32, data: &[u8], big: bool) -> std::result::Result<Vec<f64>, String> {
    macro_rules! conv {
        ($t:ty, $n:expr) => {
            data.chunks_exact($n)
                .map(|c| {
                    let a: [u8; $n] = c.try_into().unwrap_or([0; $n]);
                    (if big {
                        <$t>::from_be_bytes(a)
                    } else {
                        <$t>::from_le_bytes(a)
                    }) as f64
                })
                .collect()
        };
    }
    Ok(match ty {
        MI_INT8 => data.iter().map(|&b| b as i8 as f64).collect(),
        MI_UINT8 => data.iter().map(|&b| b as f64).collect(),
        MI_INT16 => conv!(i16, 2),
        MI_UINT16 => conv!(u16, 2),
        MI_INT32 => conv!(i32, 4),
        MI_UINT32 => conv!(u32, 4),
        MI_SINGLE => conv!(f32, 4),
        MI_DOUBLE => conv!(f64, 8),
        MI_INT64 => conv!(i64, 8),
        MI_UINT64 => conv!(u64, 8),
        other => return Err(format!("unsupported numeric data type {other}")),
    })
}

fn parse_matrix(data: &[u8], big: bool) -> std::result::Result<Option<MatArray>, String> {
    let mut c = Cursor {
        b: data,
        pos: 0,
        big,
    };
    let (fty, flags) = c.element()?;
    if fty != MI_UINT32 || flags.len() < 8 {
        return Err("matrix without array flags".into());
    }
    let class = if big { flags[3] } else { flags[0] };
    let complex = (if big { flags[2] } else { flags[1] }) & 0x08 != 0;
    let (dty, dims) = c.element()?;
    if dty != MI_INT32 {
        return Err("matrix without dimensions".into());
    }
    let dims: Vec<usize> = numbers(dty, dims, big)?
        .into_iter()
        .map(|d| d.max(0.0) as usize)
        .collect();
    let (_, name) = c.element()?;
    let name = String::from_utf8_lossy(name).into_owned();
    if !NUMERIC_CLASSES.contains(&class) || complex {
        return Ok(None);
    }
    let (rty, real) = c.element()?;
    let values = numbers(rty, real, big)?;
    let count = dims.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
    if count != Some(values.len()) {
        return Err(format!(
            "variable {name:?}: {} values for dimensions {dims:?}",
            values.len()
        ));
    }
    Ok(Some(MatArray {
        name,
        dims,
        data: values,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    fn tag(ty: u32, n: usize) -> Vec<u8> {
        let mut v = ty.to_le_bytes().to_vec();
        v.extend_from_slice(&(n as u32).to_le_bytes());
        v
    }

    fn padded(mut v: Vec<u8>) -> Vec<u8> {
        while !v.len().is_multiple_of(8) {
            v.push(0);
        }
        v
    }

    /// A MAT-file matrix element of doubles, written by hand from the spec.
    fn matrix(name: &str, dims: &[i32], values: &[f64], small_name: bool) -> Vec<u8> {
        let mut body = tag(MI_UINT32, 8);
        body.extend_from_slice(&[6, 0, 0, 0, 0, 0, 0, 0]); // mxDOUBLE_CLASS
        let mut d = tag(MI_INT32, dims.len() * 4);
        for x in dims {
            d.extend_from_slice(&x.to_le_bytes());
        }
        body.extend(padded(d));
        if small_name && name.len() <= 4 {
            let mut n = ((name.len() as u32) << 16 | MI_INT8).to_le_bytes().to_vec();
            n.extend_from_slice(name.as_bytes());
            body.extend(padded(n));
        } else {
            let mut n = tag(MI_INT8, name.len());
            n.extend_from_slice(name.as_bytes());
            body.extend(padded(n));
        }
        let mut r = tag(MI_DOUBLE, values.len() * 8);
        for v in values {
            r.extend_from_slice(&v.to_le_bytes());
        }
        body.extend(padded(r));
        let mut out = tag(MI_MATRIX, body.len());
        out.extend(body);
        out
    }

    fn header() -> Vec<u8> {
        let mut h = vec![b' '; 116];
        h[..10].copy_from_slice(b"MATLAB 5.0");
        h.extend_from_slice(&[0; 8]);
        h.extend_from_slice(&[0x00, 0x01]);
        h.extend_from_slice(b"IM");
        h
    }

    #[test]
    fn reads_plain_and_compressed() {
        let values: Vec<f64> = (0..24).map(|i| i as f64 * 0.5 - 3.0).collect();
        let mut file = header();
        file.extend(matrix("a", &[2, 3, 4], &values, true));
        let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::default());
        z.write_all(&matrix("Normal_gt", &[4, 6], &values, false))
            .unwrap();
        let compressed = z.finish().unwrap();
        file.extend(tag(MI_COMPRESSED, compressed.len()));
        file.extend(compressed);
        let vars = parse_mat(&file).unwrap();
        assert_eq!(vars.len(), 2);
        assert_eq!(vars[0].name, "a");
        assert_eq!(vars[0].dims, vec![2, 3, 4]);
        // Column-major: (1, 2, 3) is 1 + 2*2 + 3*6 = 23.
        assert_eq!(vars[0].at(&[1, 2, 3]), values[23]);
        assert_eq!(vars[1].name, "Normal_gt");
        assert_eq!(vars[1].data, values);
    }

    #[test]
    fn rejects_garbage() {
        assert!(parse_mat(b"short").is_err());
        let mut f = header();
        f[126] = b'X';
        assert!(parse_mat(&f).is_err());
        let mut f = header();
        f.extend(matrix("a", &[2, 2], &[1.0, 2.0, 3.0, 4.0], true));
        f.truncate(f.len() - 9);
        assert!(parse_mat(&f).unwrap_err().contains("past the end"));
        let mut f = header();
        f.extend(matrix("a", &[2, 3], &[1.0, 2.0, 3.0, 4.0], true));
        assert!(parse_mat(&f).unwrap_err().contains("4 values"));
    }
}
