//! A stack larger than memory, staged in a temporary file band by band.
//!
//! Each image is decoded once (in parallel, one image per worker thread in
//! memory) and its rows are written, at their stored precision, into the
//! file's bands: the file holds band after band, each band image after
//! image, so reading one band back reads one contiguous range. A band is then
//! an ordinary [`Stack`] of its rows, for
//! [`crate::photometric::solve_bands`].
//!
//! The file is written and read past the page cache (`O_DIRECT`, Linux)
//! where its file system allows it: a stack staged because it does not fit
//! in memory gains nothing from being cached, and fresh page-cache memory
//! can be far slower to get than the disk (on one VM: 115 MB/s through the
//! cache, 1.7 GB/s direct). Each image's piece of a band is therefore
//! padded to [`BLOCK`] bytes and moved in transfers of at most
//! [`TRANSFER`] bytes through block-aligned buffers (one per decoding
//! thread, one for reading a band back: the memory beside the band is
//! bounded whatever the band's shape); where direct I/O is refused (some
//! network and older file systems) the same layout goes through the cache,
//! and a band is read straight into its stack.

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

/// The alignment (and padding) of every transfer to and from the staging
/// file: a multiple of every logical block size `O_DIRECT` asks for.
pub const BLOCK: usize = 4096;

/// The most bytes one read or write of the staging file moves (a multiple
/// of [`BLOCK`], and so of every sample size).
pub const TRANSFER: usize = 1 << 20;

/// One block of a block-aligned buffer.
#[derive(Clone, Copy, bytemuck::Zeroable, bytemuck::Pod)]
#[repr(C, align(4096))]
struct Block([u8; BLOCK]);

/// A zeroed buffer of at least `bytes` bytes, aligned to [`BLOCK`].
fn blocks(bytes: usize) -> Result<Vec<Block>> {
    crate::limits::try_vec("a staging buffer", bytes.div_ceil(BLOCK), Block([0; BLOCK]))
}

/// `bytes` rounded up to a whole number of blocks.
fn padded(bytes: usize) -> usize {
    bytes.div_ceil(BLOCK) * BLOCK
}

/// Switches `file` to direct I/O if its file system takes it (a probe
/// write of one block at offset 0, which the staging overwrites or never
/// reads); otherwise leaves it buffered. Returns whether it is direct.
#[cfg(target_os = "linux")]
fn go_direct(file: &File) -> bool {
    use rustix::fs::{OFlags, fcntl_getfl, fcntl_setfl};
    let Ok(flags) = fcntl_getfl(file) else {
        return false;
    };
    if fcntl_setfl(file, flags | OFlags::DIRECT).is_err() {
        return false;
    }
    let mut probe = [Block([0; BLOCK])];
    if file.write_all_at(bytemuck::cast_slice(&probe), 0).is_ok()
        && file
            .read_exact_at(bytemuck::cast_slice_mut(&mut probe), 0)
            .is_ok()
    {
        return true;
    }
    // Accepted as a flag but refused on I/O: back to the page cache.
    let _ = fcntl_setfl(file, flags);
    false
}

#[cfg(not(target_os = "linux"))]
fn go_direct(_file: &File) -> bool {
    false
}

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
    /// Byte offset of each band, the stored pixels of one image in it, and
    /// the bytes of one image's piece of it (padded to [`BLOCK`]).
    offsets: Vec<u64>,
    pixels: Vec<usize>,
    piece: Vec<usize>,
    /// The file is read and written past the page cache.
    direct: bool,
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
        Self::stage_with(paths, read, mask, rows_per_band, dir, want_max, true)
    }

    /// [`StagedStack::stage`], trying direct I/O only if `try_direct`.
    fn stage_with(
        paths: &[PathBuf],
        read: &ReadOptions,
        mask: Option<&Array2<bool>>,
        rows_per_band: usize,
        dir: &Path,
        want_max: bool,
        try_direct: bool,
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
        let piece: Vec<usize> = pixels
            .iter()
            .map(|&p| padded(p * c * kind.bytes()))
            .collect();
        let mut offsets = Vec::with_capacity(bands.len());
        let mut at = 0u64;
        for &p in &piece {
            offsets.push(at);
            at += (n * p) as u64;
        }
        let file = tempfile::tempfile_in(dir).map_err(|e| Error::io(dir, e))?;
        let direct = try_direct && go_direct(&file);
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
            piece,
            direct,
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

    /// Writes image `k`'s rows (`cs` channels) into every band, in
    /// transfers of at most [`TRANSFER`] bytes, each band's piece padded
    /// with zeros to its whole number of blocks.
    fn write_image<D: Sample>(&self, k: usize, src: &[D], cs: usize) -> Result<()> {
        let c = self.c;
        let at = |i: usize, ch: usize| src[i * cs + if cs == 1 { 0 } else { ch }];
        let mut buf = blocks(TRANSFER.min(self.piece.iter().max().copied().unwrap_or(0)))?;
        let out: &mut [D] = bytemuck::cast_slice_mut(&mut buf);
        let cap = out.len();
        for (b, &(r0, r1)) in self.bands.iter().enumerate() {
            let mut off = self.offsets[b] + (k * self.piece[b]) as u64;
            let mut j = 0;
            for r in r0..r1 {
                for col in 0..self.w {
                    if self.mask.as_ref().is_some_and(|m| !m[[r, col]]) {
                        continue;
                    }
                    let i = r * self.w + col;
                    for ch in 0..c {
                        out[j] = at(i, ch);
                        j += 1;
                        if j == cap {
                            self.write_at(bytemuck::cast_slice(&out[..]), off)?;
                            off += size_of_val(out) as u64;
                            j = 0;
                        }
                    }
                }
            }
            // The last transfer: whole blocks, zeros past the samples.
            let tail = padded(j * size_of::<D>()) / size_of::<D>();
            out[j..tail].fill(D::zeroed());
            self.write_at(bytemuck::cast_slice(&out[..tail]), off)?;
        }
        Ok(())
    }

    /// The staging file's I/O errors, naming the file and its mode.
    fn io_error(&self, e: std::io::Error) -> Error {
        let name = if self.direct {
            "the staging file (direct I/O)"
        } else {
            "the staging file"
        };
        Error::io(Path::new(name), e)
    }

    fn write_at(&self, bytes: &[u8], off: u64) -> Result<()> {
        self.file
            .write_all_at(bytes, off)
            .map_err(|e| self.io_error(e))
    }

    /// Whether the file is read and written past the page cache.
    pub fn direct(&self) -> bool {
        self.direct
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
        let (off, piece) = (self.offsets[i], self.piece[i]);
        let chunk = TRANSFER.min(piece);
        let mut scratch = if self.direct {
            blocks(chunk)?
        } else {
            Vec::new()
        };
        // Image after image: straight into the band through the page cache;
        // direct, through one block-aligned transfer buffer (whole blocks,
        // the padding past each piece's samples not read).
        let read = |dst: &mut [u8]| -> Result<()> {
            let one = dst.len() / self.n.max(1);
            let bytes: &mut [u8] = bytemuck::cast_slice_mut(&mut scratch);
            for (k, d) in dst.chunks_exact_mut(one.max(1)).enumerate() {
                let at = off + (k * piece) as u64;
                if !self.direct {
                    self.file
                        .read_exact_at(d, at)
                        .map_err(|e| self.io_error(e))?;
                    continue;
                }
                let mut o = 0;
                while o < one {
                    let want = chunk.min(piece - o);
                    self.file
                        .read_exact_at(&mut bytes[..want], at + o as u64)
                        .map_err(|e| self.io_error(e))?;
                    let take = want.min(one - o);
                    d[o..o + take].copy_from_slice(&bytes[..take]);
                    o += want;
                }
            }
            Ok(())
        };
        fn filled<T: bytemuck::Pod>(
            len: usize,
            mut read: impl FnMut(&mut [u8]) -> Result<()>,
        ) -> Result<Vec<T>> {
            let mut v = crate::limits::try_vec("a band of the staged stack", len, T::zeroed())?;
            read(bytemuck::cast_slice_mut(&mut v))?;
            Ok(v)
        }
        let store = match self.kind {
            Kind::U8 => Store::U8(filled(len, read)?),
            Kind::U16 => Store::U16(filled(len, read)?),
            Kind::F32 => Store::F32(filled(len, read)?),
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

#[cfg(test)]
mod tests {
    use super::*;

    /// 16-bit grey and 8-bit RGB images staged in bands, with and without
    /// a mask (one with a band of no pixels), direct and through the page
    /// cache: every band holds the images' pixels. Shapes: pieces under one
    /// block, pieces of several blocks with a partial last one, and pieces
    /// of more than one [`TRANSFER`].
    #[test]
    fn bands_hold_the_images_pixels_direct_or_buffered() {
        let dir = tempfile::tempdir().unwrap();
        let n = 3usize;
        let value =
            |k: usize, r: usize, col: usize, ch: usize| (k * 1000 + r * 40 + col * 3 + ch) as u16;
        for (w, h, rows, rgb) in [
            (7usize, 5usize, 2usize, true),
            (1500, 9, 2, false),
            (1500, 400, 400, false),
        ] {
            let mut grey = Vec::new();
            let mut colour = Vec::new();
            for k in 0..n {
                let g = image::ImageBuffer::<image::Luma<u16>, _>::from_fn(
                    w as u32,
                    h as u32,
                    |x, y| image::Luma([value(k, y as usize, x as usize, 0).wrapping_add(1)]),
                );
                let p = dir.path().join(format!("g{w}x{h}-{k}.png"));
                g.save(&p).unwrap();
                grey.push(p);
                if rgb {
                    let c = image::RgbImage::from_fn(w as u32, h as u32, |x, y| {
                        image::Rgb(
                            [0, 1, 2].map(|ch| (value(k, y as usize, x as usize, ch) % 251) as u8),
                        )
                    });
                    let p = dir.path().join(format!("c{w}x{h}-{k}.png"));
                    c.save(&p).unwrap();
                    colour.push(p);
                }
            }
            let pattern = Array2::from_shape_fn((h, w), |(r, col)| (r + 2 * col) % 3 != 0);
            // Rows 2 and 3 (the second band of two rows) have no pixels.
            let holed = Array2::from_shape_fn((h, w), |(r, col)| {
                !(2..4).contains(&r) && (r + col) % 2 == 0
            });
            let mut sets = vec![(&grey, 1usize)];
            if rgb {
                sets.push((&colour, 3));
            }
            for direct in [true, false] {
                for m in [None, Some(&pattern), Some(&holed)] {
                    for &(paths, c) in &sets {
                        let st = StagedStack::stage_with(
                            paths,
                            &ReadOptions::default(),
                            m,
                            rows,
                            dir.path(),
                            true,
                            direct,
                        )
                        .unwrap();
                        assert_eq!(st.dim(), (n, h, w, c));
                        assert!(direct || !st.direct());
                        for (b, &(r0, r1)) in st.bands().iter().enumerate() {
                            let band = st.band(b).unwrap();
                            let mut want = Vec::new();
                            for k in 0..n {
                                for r in r0..r1 {
                                    for col in 0..w {
                                        if m.is_some_and(|m| !m[[r, col]]) {
                                            continue;
                                        }
                                        for ch in 0..c {
                                            want.push(if c == 1 {
                                                u32::from(value(k, r, col, 0).wrapping_add(1))
                                            } else {
                                                u32::from((value(k, r, col, ch) % 251) as u8)
                                            });
                                        }
                                    }
                                }
                            }
                            let got: Vec<u32> = match band.store() {
                                Store::U16(v) => v.iter().map(|&x| u32::from(x)).collect(),
                                Store::U8(v) => v.iter().map(|&x| u32::from(x)).collect(),
                                Store::F32(_) => panic!("stored as float"),
                            };
                            assert_eq!(
                                got,
                                want,
                                "{w}x{h}, band {b}, direct {direct} (taken: {}), mask {}, {c} channels",
                                st.direct(),
                                m.is_some()
                            );
                        }
                    }
                }
            }
        }
    }
}
