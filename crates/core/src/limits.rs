//! Bounds on what one request may allocate.
//!
//! Every size, count and image header is checked against what it will
//! allocate before the allocation, and the big buffers are reserved with
//! `try_reserve`, so no input can abort the process or ask the kernel for
//! more memory than the machine has:
//!
//! - one request (a decoded stack, a rendered scene, an array read from a
//!   file) may allocate at most [`max_memory`] bytes: the environment
//!   variable `PHOTOFORM_MAX_MEMORY` (bytes, or with a suffix `K`, `M`, `G`,
//!   `T`, powers of 1024), else half of the physical memory (8 GiB if that
//!   cannot be read); [`set_max_memory`] overrides both for the process;
//! - images at most [`MAX_DIMENSION`] pixels on a side, stacks and renders
//!   at most [`MAX_IMAGES`] images.

use crate::error::{Error, Result};

/// The environment variable that sets [`max_memory`].
pub const MEMORY_ENV: &str = "PHOTOFORM_MAX_MEMORY";

/// The largest image side accepted (pixels), as in common decoders.
pub const MAX_DIMENSION: usize = 65_535;

/// The most worker threads a pool may be asked for (`--jobs`,
/// `PHOTOFORM_NUM_THREADS`, `photoform.set_num_threads`): each reserves a
/// stack.
pub const MAX_THREADS: usize = 1024;

/// The most images in one stack or render.
pub const MAX_IMAGES: usize = 100_000;

/// Used when the physical memory cannot be read.
const FALLBACK_MEMORY: u64 = 8 << 30;

/// A limit set by [`set_max_memory`] (0: none).
static OVERRIDE: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

/// Sets the limit for this process (`None`: back to the environment
/// variable or the default). Front ends and tests use it.
pub fn set_max_memory(bytes: Option<u64>) {
    OVERRIDE.store(
        bytes.unwrap_or(0).max(u64::from(bytes.is_some())),
        std::sync::atomic::Ordering::Relaxed,
    );
}

/// The most bytes one request may allocate (see the module docs).
pub fn max_memory() -> u64 {
    let set = OVERRIDE.load(std::sync::atomic::Ordering::Relaxed);
    if set > 0 {
        return set;
    }
    if let Some(v) = std::env::var_os(MEMORY_ENV)
        && let Some(b) = v.to_str().and_then(parse_size)
    {
        return b;
    }
    physical_memory().map_or(FALLBACK_MEMORY, |m| m / 2)
}

/// Where the limit comes from, in words.
fn limit_source() -> String {
    if OVERRIDE.load(std::sync::atomic::Ordering::Relaxed) > 0 {
        "set by the program".into()
    } else if std::env::var_os(MEMORY_ENV)
        .and_then(|v| v.to_str().and_then(parse_size))
        .is_some()
    {
        format!("set by {MEMORY_ENV}")
    } else {
        format!("half the physical memory; {MEMORY_ENV} changes it")
    }
}

/// `123`, `512M`, `4G`, `1.5G` (powers of 1024) as bytes.
pub fn parse_size(s: &str) -> Option<u64> {
    let s = s.trim();
    let (num, mult) = match s.char_indices().last()? {
        (i, c) if c.is_ascii_alphabetic() => {
            let m = match c.to_ascii_uppercase() {
                'B' => 1u64,
                'K' => 1 << 10,
                'M' => 1 << 20,
                'G' => 1 << 30,
                'T' => 1 << 40,
                _ => return None,
            };
            (&s[..i], m)
        }
        _ => (s, 1),
    };
    let v: f64 = num.trim().parse().ok()?;
    (v.is_finite() && v >= 0.0 && v * (mult as f64) < 1.8e19).then_some((v * mult as f64) as u64)
}

/// `MemTotal` of `/proc/meminfo`, in bytes.
fn physical_memory() -> Option<u64> {
    // Read once: every image read and large allocation asks, and the
    // kernel writes the whole of /proc/meminfo for each read (2 % of a
    // 96-image `ps` run when it was read each time).
    static TOTAL: std::sync::OnceLock<Option<u64>> = std::sync::OnceLock::new();
    *TOTAL.get_or_init(read_physical_memory)
}

fn read_physical_memory() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    kb.checked_mul(1024)
}

/// Bytes in words: `1.5 GiB`.
pub fn human(bytes: u128) -> String {
    let units = ["bytes", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB"];
    let mut v = bytes as f64;
    let mut u = 0;
    while v >= 1024.0 && u + 1 < units.len() {
        v /= 1024.0;
        u += 1;
    }
    if u == 0 {
        format!("{bytes} bytes")
    } else {
        format!("{v:.1} {}", units[u])
    }
}

/// The product of `dims` and `element` bytes, without overflow.
pub fn bytes_of(dims: &[usize], element: usize) -> u128 {
    dims.iter()
        .fold(element as u128, |a, &d| a.saturating_mul(d as u128))
}

/// Checks that `what` may allocate `bytes`.
///
/// # Errors
/// [`Error::TooLarge`] naming `what`, the size and the limit.
pub fn check_memory(what: &str, bytes: u128) -> Result<()> {
    let limit = max_memory();
    if bytes > limit as u128 {
        return Err(Error::TooLarge {
            what: what.into(),
            message: format!(
                "needs {}, above the memory limit of {} ({})",
                human(bytes),
                human(limit as u128),
                limit_source()
            ),
        });
    }
    Ok(())
}

/// Checks an image size `w x h` (from a header or a request).
///
/// # Errors
/// [`Error::TooLarge`] for a side above [`MAX_DIMENSION`].
pub fn check_dimensions(what: &str, width: usize, height: usize) -> Result<()> {
    if width > MAX_DIMENSION || height > MAX_DIMENSION {
        return Err(Error::TooLarge {
            what: what.into(),
            message: format!(
                "{width}x{height} pixels; at most {MAX_DIMENSION} pixels on a side are accepted"
            ),
        });
    }
    Ok(())
}

/// An empty vector with room for `n` elements, after [`check_memory`].
fn try_reserve<T>(what: &str, n: usize) -> Result<Vec<T>> {
    let bytes = bytes_of(&[n], std::mem::size_of::<T>());
    check_memory(what, bytes)?;
    let mut v = Vec::new();
    v.try_reserve_exact(n).map_err(|_| Error::TooLarge {
        what: what.into(),
        message: format!("cannot allocate {}: out of memory", human(bytes)),
    })?;
    Ok(v)
}

/// A vector of `n` copies of `value`, allocated with `try_reserve` after
/// [`check_memory`].
///
/// # Errors
/// [`Error::TooLarge`] if over the limit or the allocator refuses.
pub fn try_vec<T: Clone>(what: &str, n: usize, value: T) -> Result<Vec<T>> {
    let mut v = try_reserve(what, n)?;
    v.resize(n, value);
    Ok(v)
}

/// [`try_vec`] filled in parallel (rayon): for outputs of many megabytes,
/// which a serial fill would write on one core before a parallel solve.
///
/// # Errors
/// As [`try_vec`].
pub fn try_vec_par<T: Clone + Send + Sync>(what: &str, n: usize, value: T) -> Result<Vec<T>> {
    use rayon::prelude::*;
    let mut v = try_reserve(what, n)?;
    v.par_extend(rayon::iter::repeat_n(value, n));
    Ok(v)
}

/// A zero-filled array of `shape`, allocated as [`try_vec`].
///
/// # Errors
/// As [`try_vec`].
pub fn try_zeros<A, Sh>(what: &str, shape: Sh) -> Result<ndarray::Array<A, Sh::Dim>>
where
    A: Clone + num_traits::Zero,
    Sh: ndarray::IntoDimension,
{
    let dim = shape.into_dimension();
    let n = ndarray::Dimension::size_checked(&dim).ok_or_else(|| Error::TooLarge {
        what: what.into(),
        message: "the array's size overflows".into(),
    })?;
    let v = try_vec(what, n, A::zero())?;
    ndarray::Array::from_shape_vec(dim, v)
        .map_err(|e| Error::shape(what, "a valid shape", e.to_string()))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn sizes_parse() {
        assert_eq!(parse_size("123"), Some(123));
        assert_eq!(parse_size("4K"), Some(4096));
        assert_eq!(parse_size("1.5g"), Some(3 << 29));
        assert_eq!(parse_size("2T"), Some(2 << 40));
        assert_eq!(parse_size("x"), None);
        assert_eq!(parse_size("-1"), None);
        assert_eq!(parse_size("1Q"), None);
    }

    #[test]
    fn huge_requests_are_errors_not_aborts() {
        let e = try_vec::<f32>("images", usize::MAX / 2, 0.0).unwrap_err();
        assert!(matches!(e, Error::TooLarge { .. }), "{e}");
        assert!(e.to_string().contains("images"), "{e}");
        let e = try_zeros::<f32, _>("stack", (100_000, 100_000, 100)).unwrap_err();
        assert!(e.to_string().contains("memory limit"), "{e}");
        assert!(check_dimensions("x.png", 70_000, 10).is_err());
        let a = try_zeros::<f32, _>("small", (2, 3)).unwrap();
        assert_eq!(a.dim(), (2, 3));
    }

    #[test]
    fn human_sizes() {
        assert_eq!(human(512), "512 bytes");
        assert_eq!(human(3 << 29), "1.5 GiB");
    }
}
