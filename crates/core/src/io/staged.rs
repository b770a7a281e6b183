//! A stack larger than memory, staged in a temporary file band by band.
//!
//! Each image is decoded once (in parallel, one image per worker thread in
//! memory) and its rows are written, at their stored precision, into the
//! file's bands: the file holds band after band, each band image after
//! image, so reading one band back is one contiguous read. A band is then
//! an ordinary [`Stack`] of its rows, for
//! [`crate::photometric::solve_bands`].

use crate::error::{Error, Result};
use crate::io::image::{NativeSamples, ReadOptions, read_image_info, read_image_native};
use crate::photometric::{Stack, Store};
use ndarray::{Array2, s};
use rayon::prelude::*;
use std::fs::File;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};

/// The stored sample type of a staged stack.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    U8,
    U16,
    F32,
}

impl Kind {
    fn bytes(self) -> usize {
        match self {
            Kind::U8 => 1,
            Kind::U16 => 2,
            Kind::F32 => 4,
        }
    }
}

/// A stack staged in a temporary file (deleted when dropped), read back one
/// band of rows at a time.
#[derive(Debug)]
pub struct StagedStack {
    file: File,
    n: usize,
    h: usize,
    w: usize,
    c: usize,
    kind: Kind,
    bits: u8,
    /// Every image had equal channels: bands are squeezed to one channel.
    grey: bool,
    mask: Option<Array2<bool>>,
    bands: Vec<(usize, usize)>,
    /// Byte offset of each band, and the stored pixels of one image in it.
    offsets: Vec<u64>,
    pixels: Vec<usize>,
    /// The per-pixel maximum over the images (grey: channel mean).
    max: Option<Array2<f32>>,
}

impl StagedStack {
    /// The rows per band that keep a band of `n` images of width `w` with
    /// `c` channels of `bits`-bit samples within `budget` bytes (at least 1).
    pub fn rows_per_band(budget: u64, n: usize, w: usize, c: usize, bits: u8) -> usize {
        let row = (n * w * c * sample_bytes(bits)).max(1) as u64;
        (budget / row).max(1) as usize
    }

    /// Stages `paths` (in order) in a temporary file in `dir`, in bands of
    /// `rows_per_band` rows, keeping only the pixels of `mask` if given.
    /// With `want_max` the per-pixel maximum over the images is kept too
    /// (for an automatic mask).
    ///
    /// # Errors
    /// The first unreadable file (in order), images of different sizes (from
    /// the headers, before any decoding), a mask of another size, or the
    /// staging file's I/O errors, naming it.
    pub fn stage(
        paths: &[PathBuf],
        read: &ReadOptions,
        mask: Option<&Array2<bool>>,
        rows_per_band: usize,
        dir: &Path,
        want_max: bool,
    ) -> Result<StagedStack> {
        if paths.is_empty() {
            return Err(Error::Empty("no images to read".into()));
        }
        let infos: Vec<_> = paths
            .par_iter()
            .map(|p| read_image_info(p))
            .collect::<Result<_>>()?;
        let (w, h) = (infos[0].width, infos[0].height);
        for (i, info) in infos.iter().enumerate() {
            if (info.height, info.width) != (h, w) {
                return Err(Error::shape(
                    format!("image {}", paths[i].display()),
                    format!("the size of {} ({w}x{h})", paths[0].display()),
                    format!("{}x{}", info.width, info.height),
                ));
            }
        }
        crate::check::mask(mask.map(|m| m.view()).as_ref(), h, w, "the images'")?;
        let bits = infos.iter().map(|i| i.bits).max().unwrap_or(8);
        let kind = match (read.srgb, bits) {
            (false, 8) => Kind::U8,
            (false, 16) => Kind::U16,
            _ => Kind::F32,
        };
        let c = if infos.iter().any(|i| i.channels == 3) {
            3
        } else {
            1
        };
        let n = paths.len();
        let rows = rows_per_band.max(1);
        let bands: Vec<(usize, usize)> = (0..h)
            .step_by(rows)
            .map(|r0| (r0, (r0 + rows).min(h)))
            .collect();
        let pixels: Vec<usize> = bands
            .iter()
            .map(|&(r0, r1)| match mask {
                Some(m) => m.slice(s![r0..r1, ..]).iter().filter(|&&v| v).count(),
                None => (r1 - r0) * w,
            })
            .collect();
        let mut offsets = Vec::with_capacity(bands.len());
        let mut at = 0u64;
        for &p in &pixels {
            offsets.push(at);
            at += (n * p * c * kind.bytes()) as u64;
        }
        let file = tempfile::tempfile_in(dir).map_err(|e| Error::io(dir, e))?;
        // The automatic mask's maxima as the in-memory stack computes them:
        // the channel mean over the stack's channels (a grey image in a
        // colour stack replicated), or the one channel if every image turns
        // out grey (decided after all are read, so both are kept).
        let atomics = |on: bool| -> Vec<AtomicU32> {
            if on {
                (0..h * w).map(|_| AtomicU32::new(0)).collect()
            } else {
                Vec::new()
            }
        };
        let max = atomics(want_max);
        let max_first = atomics(want_max && c == 3);
        let grey = AtomicBool::new(c == 3);
        let staged = StagedStack {
            file,
            n,
            h,
            w,
            c,
            kind,
            bits,
            grey: false,
            mask: mask.cloned(),
            bands,
            offsets,
            pixels,
            max: None,
        };
        (0..n).into_par_iter().try_for_each(|k| {
            let img = read_image_native(&paths[k], read)?;
            if (img.height, img.width) != (h, w) {
                return Err(Error::shape(
                    format!("image {}", paths[k].display()),
                    format!("the size of {} ({w}x{h})", paths[0].display()),
                    format!("{}x{}", img.width, img.height),
                ));
            }
            let cs = img.channels;
            match (kind, &img.samples) {
                (Kind::U8, NativeSamples::U8(v)) => staged.write_image(k, v, cs, |x| x)?,
                (Kind::U16, NativeSamples::U8(v)) => {
                    staged.write_image(k, v, cs, |x| u16::from(x) * 257)?
                }
                (Kind::U16, NativeSamples::U16(v)) => staged.write_image(k, v, cs, |x| x)?,
                (Kind::F32, NativeSamples::U8(v)) => {
                    staged.write_image(k, v, cs, |x| f32::from(x) / 255.0)?
                }
                (Kind::F32, NativeSamples::U16(v)) => {
                    staged.write_image(k, v, cs, |x| f32::from(x) / 65535.0)?
                }
                (Kind::F32, NativeSamples::F32(v)) => staged.write_image(k, v, cs, |x| x)?,
                _ => {
                    return Err(Error::format(
                        &paths[k],
                        "the decoded sample type differs from the header's",
                    ));
                }
            }
            if c == 3 && (cs == 3) && !img_is_grey(&img.samples) {
                grey.store(false, Ordering::Relaxed);
            }
            if want_max {
                accumulate_max(&max, &img.samples, cs, c);
                if c == 3 {
                    accumulate_max(&max_first, &img.samples, cs, 1);
                }
            }
            Ok(())
        })?;
        let mut staged = staged;
        staged.grey = grey.load(Ordering::Relaxed);
        if want_max {
            let src = if staged.grey { &max_first } else { &max };
            let v: Vec<f32> = src
                .iter()
                .map(|a| f32::from_bits(a.load(Ordering::Relaxed)))
                .collect();
            staged.max = Some(
                Array2::from_shape_vec((h, w), v)
                    .map_err(|e| Error::shape("max", "h x w", e.to_string()))?,
            );
        }
        Ok(staged)
    }

    /// Writes image `k`'s rows into every band.
    fn write_image<S: Copy, D: bytemuck::Pod + Default>(
        &self,
        k: usize,
        src: &[S],
        cs: usize,
        conv: impl Fn(S) -> D,
    ) -> Result<()> {
        let c = self.c;
        let at = |i: usize, ch: usize| src[i * cs + if cs == 1 { 0 } else { ch }];
        let mut buf: Vec<D> = Vec::new();
        for (b, &(r0, r1)) in self.bands.iter().enumerate() {
            buf.clear();
            buf.reserve(self.pixels[b] * c);
            for r in r0..r1 {
                for col in 0..self.w {
                    if self.mask.as_ref().is_some_and(|m| !m[[r, col]]) {
                        continue;
                    }
                    let i = r * self.w + col;
                    for ch in 0..c {
                        buf.push(conv(at(i, ch)));
                    }
                }
            }
            let bytes: &[u8] = bytemuck::cast_slice(&buf);
            let off = self.offsets[b] + (k * bytes.len()) as u64;
            self.file
                .write_all_at(bytes, off)
                .map_err(|e| Error::io(Path::new("the staging file"), e))?;
        }
        Ok(())
    }

    /// `(n, h, w, c)` of the stack as it will be solved (one channel if
    /// every image is grey stored as RGB).
    pub fn dim(&self) -> (usize, usize, usize, usize) {
        (self.n, self.h, self.w, if self.grey { 1 } else { self.c })
    }

    /// Bits per sample of the files.
    pub fn bits(&self) -> u8 {
        self.bits
    }

    /// The row ranges of the bands.
    pub fn bands(&self) -> &[(usize, usize)] {
        &self.bands
    }

    /// The per-pixel maximum over the images, if staged with it.
    pub fn max(&self) -> Option<&Array2<f32>> {
        self.max.as_ref()
    }

    /// Bytes of the largest band in memory.
    pub fn band_bytes(&self) -> usize {
        self.pixels.iter().max().copied().unwrap_or(0) * self.n * self.c * self.kind.bytes()
    }

    /// Reads band `i` back as a stack of its rows (packed to the mask's
    /// pixels of those rows if staged with a mask).
    ///
    /// # Errors
    /// The staging file's I/O errors.
    pub fn band(&self, i: usize) -> Result<Stack> {
        let (r0, r1) = self.bands[i];
        let len = self.n * self.pixels[i] * self.c;
        fn read<T: bytemuck::Pod + Default + Clone>(
            file: &File,
            off: u64,
            len: usize,
        ) -> Result<Vec<T>> {
            let mut v = vec![T::default(); len];
            file.read_exact_at(bytemuck::cast_slice_mut(&mut v), off)
                .map_err(|e| Error::io(Path::new("the staging file"), e))?;
            Ok(v)
        }
        let off = self.offsets[i];
        let store = match self.kind {
            Kind::U8 => Store::U8(read(&self.file, off, len)?),
            Kind::U16 => Store::U16(read(&self.file, off, len)?),
            Kind::F32 => Store::F32(read(&self.file, off, len)?),
        };
        let mut stack = match &self.mask {
            Some(m) => {
                Stack::new_packed(self.n, self.c, m.slice(s![r0..r1, ..]).to_owned(), store)?
            }
            None => Stack::new((self.n, r1 - r0, self.w, self.c), store)?,
        };
        if self.grey {
            stack.squeeze_grey();
        }
        Ok(stack)
    }
}

fn sample_bytes(bits: u8) -> usize {
    match bits {
        8 => 1,
        16 => 2,
        _ => 4,
    }
}

fn img_is_grey(s: &NativeSamples) -> bool {
    fn eq<T: PartialEq + Copy>(v: &[T]) -> bool {
        v.chunks_exact(3).all(|p| p[0] == p[1] && p[0] == p[2])
    }
    match s {
        NativeSamples::U8(v) => eq(v),
        NativeSamples::U16(v) => eq(v),
        NativeSamples::F32(v) => eq(v),
    }
}

/// `max[i] = max(max[i], mean of pixel i's first `c` channels)`, a grey
/// pixel (`cs` = 1) counted `c` times, summed as the in-memory automatic
/// mask sums (non-negative floats compare as their bits).
fn accumulate_max(max: &[AtomicU32], s: &NativeSamples, cs: usize, c: usize) {
    fn go<T: Copy>(max: &[AtomicU32], v: &[T], cs: usize, c: usize, unit: impl Fn(T) -> f32) {
        for (m, px) in max.iter().zip(v.chunks_exact(cs)) {
            let g = (0..c)
                .map(|ch| unit(px[if cs == 1 { 0 } else { ch }]))
                .sum::<f32>()
                / c as f32;
            if g.is_finite() && g > 0.0 {
                m.fetch_max(g.to_bits(), Ordering::Relaxed);
            }
        }
    }
    match s {
        NativeSamples::U8(v) => go(max, v, cs, c, |x| f32::from(x) / 255.0),
        NativeSamples::U16(v) => go(max, v, cs, c, |x| f32::from(x) / 65535.0),
        NativeSamples::F32(v) => go(max, v, cs, c, |x| x),
    }
}
