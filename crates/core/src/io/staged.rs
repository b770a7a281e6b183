//! A stack larger than memory, staged in a temporary file band by band.
//!
//! Each image is decoded once (in parallel, one image per worker thread in
//! memory) and its rows are written, at their stored precision, into the
//! file's bands: the file holds band after band, each band image after
//! image, so reading one band back is one contiguous read. A band is then
//! an ordinary [`Stack`] of its rows, for
//! [`crate::photometric::solve_bands`].

use crate::error::{Error, Result};
use crate::io::dataset::StackHeader;
use crate::io::image::ReadOptions;
use crate::photometric::{Sample, Stack, Store};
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
        let sample = match bits {
            8 => 1,
            16 => 2,
            _ => 4,
        };
        let row = (n * w * c * sample).max(1) as u64;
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
        let head = StackHeader::read(paths, read)?;
        let (w, h, c, bits) = (head.width, head.height, head.channels, head.bits);
        crate::check::mask(mask.map(|m| m.view()).as_ref(), h, w, "the images'")?;
        let kind = match head.sample_bytes {
            1 => Kind::U8,
            2 => Kind::U16,
            _ => Kind::F32,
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
        let one = |k: usize| -> Result<()> {
            match kind {
                Kind::U8 => {
                    staged.stage_image::<u8>(&head, paths, k, read, &grey, &max, &max_first)
                }
                Kind::U16 => {
                    staged.stage_image::<u16>(&head, paths, k, read, &grey, &max, &max_first)
                }
                Kind::F32 => {
                    staged.stage_image::<f32>(&head, paths, k, read, &grey, &max, &max_first)
                }
            }
        };
        // The first error in the images' order.
        let results: Vec<Result<()>> = (0..n).into_par_iter().map(one).collect();
        results.into_iter().collect::<Result<()>>()?;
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

    /// Decodes image `k`, writes its rows into every band, and notes
    /// whether it is grey and its per-pixel maxima.
    #[allow(clippy::too_many_arguments)]
    fn stage_image<D: Sample>(
        &self,
        head: &StackHeader,
        paths: &[PathBuf],
        k: usize,
        read: &ReadOptions,
        grey: &AtomicBool,
        max: &[AtomicU32],
        max_first: &[AtomicU32],
    ) -> Result<()> {
        let (v, cs) = head.decode::<D>(paths, k, read)?;
        self.write_image(k, &v, cs)?;
        if self.c == 3 && cs == 3 && !v.chunks_exact(3).all(|p| p[0] == p[1] && p[0] == p[2]) {
            grey.store(false, Ordering::Relaxed);
        }
        if !max.is_empty() {
            accumulate_max(max, &v, cs, self.c);
        }
        if !max_first.is_empty() {
            accumulate_max(max_first, &v, cs, 1);
        }
        Ok(())
    }

    /// Writes image `k`'s rows (`cs` channels) into every band.
    fn write_image<D: Sample>(&self, k: usize, src: &[D], cs: usize) -> Result<()> {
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
                        buf.push(at(i, ch));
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

/// `max[i] = max(max[i], mean of pixel i's first `c` channels)`, a grey
/// pixel (`cs` = 1) counted `c` times, summed as the in-memory automatic
/// mask sums the stored values (non-negative floats compare as their bits).
fn accumulate_max<D: Sample>(max: &[AtomicU32], v: &[D], cs: usize, c: usize) {
    for (m, px) in max.iter().zip(v.chunks_exact(cs)) {
        let g = (0..c)
            .map(|ch| px[if cs == 1 { 0 } else { ch }].unit())
            .sum::<f32>()
            / c as f32;
        if g.is_finite() && g > 0.0 {
            m.fetch_max(g.to_bits(), Ordering::Relaxed);
        }
    }
}
