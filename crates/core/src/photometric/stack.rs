//! An image stack held at the precision it was stored in, optionally only
//! its masked pixels.
//!
//! A 16-bit stack stays 16-bit until a solve's chunk gathers it (the scale
//! `1 / 65535` is folded into the per-light factors there), and a stack read
//! with a mask holds only the pixels inside it: the DiLiGenT ball (96
//! images, 612x512, RGB, 5 % of the pixels in the mask) is 9 MB instead of
//! 361 MB of float. Every reader of pixel values (the solve, the automatic
//! mask, image rejection, intensity estimation) goes through [`Source`],
//! which `ArrayView4<f32>` (the Python and library path) implements too.

use crate::error::{Error, Result};
use crate::io::image::NativeSamples;
use ndarray::{Array2, Array4, ArrayView2, ArrayView4, Axis};

/// A sample type a [`Stack`] stores (`u8`, `u16`, `f32`).
pub trait Sample: Copy + Default + PartialEq + Send + Sync + bytemuck::Pod + 'static {
    /// The intensity of a stored value: the same division the float decoder
    /// makes (`v / 255`, `v / 65535`), so a stack solved at its stored
    /// precision gives the bits of its float copy.
    fn unit(self) -> f32;
    /// Decoded samples as this type: moved when they already are, 8-bit
    /// widened to 16 (`v * 257`, exact), integers to float (`unit`); `None`
    /// for a type narrower than the samples.
    fn from_native(samples: NativeSamples) -> Option<Vec<Self>>;
    /// The samples as a [`Store`].
    fn store(v: Vec<Self>) -> Store;
    /// Contiguous samples as a [`Row`].
    fn row(s: &[Self]) -> Row<'_>;
}

impl Sample for u8 {
    #[inline(always)]
    fn unit(self) -> f32 {
        f32::from(self) / 255.0
    }
    fn from_native(samples: NativeSamples) -> Option<Vec<Self>> {
        match samples {
            NativeSamples::U8(v) => Some(v),
            _ => None,
        }
    }
    fn store(v: Vec<Self>) -> Store {
        Store::U8(v)
    }
    fn row(s: &[Self]) -> Row<'_> {
        Row::U8(s)
    }
}

impl Sample for u16 {
    #[inline(always)]
    fn unit(self) -> f32 {
        f32::from(self) / 65535.0
    }
    fn from_native(samples: NativeSamples) -> Option<Vec<Self>> {
        match samples {
            NativeSamples::U8(v) => Some(v.into_iter().map(|x| u16::from(x) * 257).collect()),
            NativeSamples::U16(v) => Some(v),
            NativeSamples::F32(_) => None,
        }
    }
    fn store(v: Vec<Self>) -> Store {
        Store::U16(v)
    }
    fn row(s: &[Self]) -> Row<'_> {
        Row::U16(s)
    }
}

impl Sample for f32 {
    #[inline(always)]
    fn unit(self) -> f32 {
        self
    }
    fn from_native(samples: NativeSamples) -> Option<Vec<Self>> {
        Some(match samples {
            NativeSamples::U8(v) => v.into_iter().map(u8::unit).collect(),
            NativeSamples::U16(v) => v.into_iter().map(u16::unit).collect(),
            NativeSamples::F32(v) => v,
        })
    }
    fn store(v: Vec<Self>) -> Store {
        Store::F32(v)
    }
    fn row(s: &[Self]) -> Row<'_> {
        Row::F32(s)
    }
}

/// The samples of a [`Stack`], image-major: `[image][pixel][channel]`.
#[derive(Debug, Clone, PartialEq)]
pub enum Store {
    /// 8-bit samples (intensity = value / 255).
    U8(Vec<u8>),
    /// 16-bit samples (intensity = value / 65535).
    U16(Vec<u16>),
    /// Float samples, used as they are.
    F32(Vec<f32>),
}

impl Store {
    /// Bytes per sample.
    pub fn sample_bytes(&self) -> usize {
        match self {
            Store::U8(_) => 1,
            Store::U16(_) => 2,
            Store::F32(_) => 4,
        }
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        match self {
            Store::U8(v) => v.len(),
            Store::U16(v) => v.len(),
            Store::F32(v) => v.len(),
        }
    }

    /// Whether there are no samples.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The factor from a stored value to an intensity.
    pub fn scale(&self) -> f32 {
        match self {
            Store::U8(_) => 1.0 / 255.0,
            Store::U16(_) => 1.0 / 65535.0,
            Store::F32(_) => 1.0,
        }
    }

    fn slice(&self, range: std::ops::Range<usize>) -> Row<'_> {
        match self {
            Store::U8(v) => Row::U8(v.get(range).unwrap_or(&[])),
            Store::U16(v) => Row::U16(v.get(range).unwrap_or(&[])),
            Store::F32(v) => Row::F32(v.get(range).unwrap_or(&[])),
        }
    }

    /// Sample `i` as an intensity (0 past the end: an unread stack).
    fn get(&self, i: usize) -> f32 {
        match self {
            Store::U8(v) => v.get(i).map_or(0.0, |&x| x.unit()),
            Store::U16(v) => v.get(i).map_or(0.0, |&x| x.unit()),
            Store::F32(v) => v.get(i).copied().unwrap_or(0.0),
        }
    }
}

/// The samples of one image row, as a [`Source`] hands them to a reader.
#[derive(Debug, Clone, Copy)]
pub enum Row<'a> {
    /// Contiguous float samples, `pixel * c + channel`.
    F32(&'a [f32]),
    /// Contiguous 16-bit samples.
    U16(&'a [u16]),
    /// Contiguous 8-bit samples.
    U8(&'a [u8]),
    /// A strided float row `(w, c)` (a view with unusual strides).
    View(ArrayView2<'a, f32>),
}

/// Read access to a stack `(n, h, w, c)` of linear intensities.
pub trait Source: Sync {
    /// `(n, h, w, c)`.
    fn dims(&self) -> (usize, usize, usize, usize);
    /// The stored samples of row `r` of image `k`: every pixel of the row,
    /// or only the masked ones (in column order) when [`Source::packed`].
    fn row(&self, k: usize, r: usize) -> Row<'_>;
    /// The stored samples of rows `r0..r1` of image `k` as one contiguous
    /// run (the rows' [`Source::row`]s, in order), if the source holds them
    /// so; `None` otherwise (a strided view). The solve then streams a chunk
    /// of rows as one span rather than row by row.
    fn rows(&self, k: usize, r0: usize, r1: usize) -> Option<Row<'_>> {
        let _ = (k, r0, r1);
        None
    }
    /// The mask whose pixels alone are stored, if any.
    fn packed(&self) -> Option<&Array2<bool>>;
    /// The intensity of image `k` at `(r, col)`, channel `ch` (0 outside a
    /// packed stack's mask).
    fn value(&self, k: usize, r: usize, col: usize, ch: usize) -> f32;
}

impl Source for ArrayView4<'_, f32> {
    fn dims(&self) -> (usize, usize, usize, usize) {
        self.dim()
    }

    fn row(&self, k: usize, r: usize) -> Row<'_> {
        let row = self.index_axis(Axis(0), k).index_axis_move(Axis(0), r);
        match row.to_slice() {
            Some(s) => Row::F32(s),
            None => Row::View(row),
        }
    }

    fn rows(&self, k: usize, r0: usize, r1: usize) -> Option<Row<'_>> {
        // A standard-layout view (numpy's C order): offsets, no slicing (the
        // solve asks once per image and chunk; slicing was 10 % of a
        // least-squares solve). Otherwise the image's rows, if contiguous.
        let (n, h, w, c) = self.dim();
        if k >= n || r0 > r1 || r1 > h {
            return None;
        }
        if let Some(all) = self.as_slice() {
            return all
                .get((k * h + r0) * w * c..(k * h + r1) * w * c)
                .map(Row::F32);
        }
        let rows = self
            .index_axis(Axis(0), k)
            .slice_move(ndarray::s![r0..r1, .., ..]);
        rows.to_slice().map(Row::F32)
    }

    fn packed(&self) -> Option<&Array2<bool>> {
        None
    }

    fn value(&self, k: usize, r: usize, col: usize, ch: usize) -> f32 {
        self[[k, r, col, ch]]
    }
}

/// A borrowed stack `(n, h, w, c)` in standard layout, read at its stored
/// precision (`u8`, `u16` or `f32`) as a [`Stack`] of the same samples is:
/// a caller's 16-bit array (Python's `uint16`) is solved without a float
/// copy of it.
#[derive(Debug, Clone, Copy)]
pub struct StoredView<'a, T: Sample> {
    dims: (usize, usize, usize, usize),
    data: &'a [T],
}

impl<'a, T: Sample> StoredView<'a, T> {
    /// The view, if it is in standard (C-contiguous) layout.
    pub fn new(view: ArrayView4<'a, T>) -> Option<Self> {
        let dims = view.dim();
        view.to_slice().map(|data| StoredView { dims, data })
    }
}

impl<T: Sample> Source for StoredView<'_, T> {
    fn dims(&self) -> (usize, usize, usize, usize) {
        self.dims
    }

    fn row(&self, k: usize, r: usize) -> Row<'_> {
        let (_, h, w, c) = self.dims;
        let start = (k * h + r) * w * c;
        T::row(self.data.get(start..start + w * c).unwrap_or(&[]))
    }

    fn rows(&self, k: usize, r0: usize, r1: usize) -> Option<Row<'_>> {
        let (_, h, w, c) = self.dims;
        let start = (k * h + r0) * w * c;
        let end = (k * h + r1) * w * c;
        self.data.get(start..end).map(T::row)
    }

    fn packed(&self) -> Option<&Array2<bool>> {
        None
    }

    fn value(&self, k: usize, r: usize, col: usize, ch: usize) -> f32 {
        let (_, h, w, c) = self.dims;
        self.data
            .get(((k * h + r) * w + col) * c + ch)
            .map_or(0.0, |&v| v.unit())
    }
}

/// An owned image stack `(n, h, w, c)`, `c` = 1 or 3, at its stored
/// precision, holding every pixel or only those of a mask.
#[derive(Debug, Clone, PartialEq)]
pub struct Stack {
    n: usize,
    h: usize,
    w: usize,
    c: usize,
    store: Store,
    /// The mask whose pixels alone are stored.
    mask: Option<Array2<bool>>,
    /// `h + 1` offsets: the stored index of each row's first pixel.
    row_start: Vec<usize>,
    /// Packed stacks: the stored index of every pixel (`u32::MAX` outside).
    index: Vec<u32>,
    /// Only the dimensions are known (the images were not read).
    unread: bool,
}

impl Default for Stack {
    /// An empty stack (no images, no pixels).
    fn default() -> Self {
        Stack {
            n: 0,
            h: 0,
            w: 0,
            c: 1,
            store: Store::F32(Vec::new()),
            mask: None,
            row_start: vec![0],
            index: Vec::new(),
            unread: false,
        }
    }
}

impl Stack {
    /// A stack of every pixel from samples `[image][row][column][channel]`.
    ///
    /// # Errors
    /// [`Error::Shape`] when the sample count is not `n h w c`, or `c` is
    /// not 1 or 3.
    pub fn new(dims: (usize, usize, usize, usize), store: Store) -> Result<Self> {
        let (n, h, w, c) = dims;
        check_channels(c)?;
        if store.len() != n * h * w * c {
            return Err(Error::shape(
                "stack",
                format!("{n}x{h}x{w}x{c} = {} samples", n * h * w * c),
                format!("{} samples", store.len()),
            ));
        }
        Ok(Stack {
            n,
            h,
            w,
            c,
            store,
            mask: None,
            row_start: (0..=h).map(|r| r * w).collect(),
            index: Vec::new(),
            unread: false,
        })
    }

    /// A stack of only the pixels of `mask`, from samples
    /// `[image][masked pixel in row-major order][channel]`.
    ///
    /// # Errors
    /// [`Error::Shape`] when the sample count does not match.
    pub fn new_packed(n: usize, c: usize, mask: Array2<bool>, store: Store) -> Result<Self> {
        check_channels(c)?;
        let (h, w) = mask.dim();
        let (row_start, index) = packing(&mask);
        let p = row_start[h];
        if store.len() != n * p * c {
            return Err(Error::shape(
                "stack",
                format!(
                    "{n} images x {p} masked pixels x {c} = {} samples",
                    n * p * c
                ),
                format!("{} samples", store.len()),
            ));
        }
        Ok(Stack {
            n,
            h,
            w,
            c,
            store,
            mask: Some(mask),
            row_start,
            index,
            unread: false,
        })
    }

    /// The float stack `(n, h, w, c)` as a [`Stack`] (no copy when it is in
    /// standard layout).
    ///
    /// # Errors
    /// As [`Stack::new`].
    pub fn from_f32(images: Array4<f32>) -> Result<Self> {
        let dims = images.dim();
        let v = if images.is_standard_layout() {
            images.into_raw_vec_and_offset().0
        } else {
            images.iter().copied().collect()
        };
        Self::new(dims, Store::F32(v))
    }

    /// A stack of these dimensions whose images were not read (a dataset
    /// loaded with [`crate::io::LoadOptions::skip_images`], to plan a banded
    /// solve): it holds no samples, reads as 0, and [`crate::photometric::solve_stack`]
    /// refuses it.
    pub fn unread(dims: (usize, usize, usize, usize)) -> Stack {
        let (n, h, w, c) = dims;
        Stack {
            n,
            h,
            w,
            c,
            store: Store::U8(Vec::new()),
            mask: None,
            row_start: (0..=h).map(|r| r * w).collect(),
            index: Vec::new(),
            unread: true,
        }
    }

    /// Whether the images were not read ([`Stack::unread`]).
    pub fn is_unread(&self) -> bool {
        self.unread
    }

    /// `(n, h, w, c)`.
    pub fn dim(&self) -> (usize, usize, usize, usize) {
        (self.n, self.h, self.w, self.c)
    }

    /// The stored samples.
    pub fn store(&self) -> &Store {
        &self.store
    }

    /// Pixels stored per image (`h w`, or the mask's count).
    pub fn pixels(&self) -> usize {
        self.row_start[self.h]
    }

    /// The mask whose pixels alone are stored.
    pub fn mask(&self) -> Option<&Array2<bool>> {
        self.mask.as_ref()
    }

    /// Bytes of the samples.
    pub fn nbytes(&self) -> usize {
        self.store.len() * self.store.sample_bytes()
    }

    /// The stack of the images `idx`, in that order.
    ///
    /// # Errors
    /// [`Error::Shape`] for an index out of range.
    pub fn select(&self, idx: &[usize]) -> Result<Stack> {
        if let Some(&k) = idx.iter().find(|&&k| k >= self.n) {
            return Err(Error::shape(
                "image index",
                format!("below {}", self.n),
                k.to_string(),
            ));
        }
        let per = self.pixels() * self.c;
        fn pick<T: Copy>(v: &[T], idx: &[usize], per: usize) -> Vec<T> {
            let mut out = Vec::with_capacity(idx.len() * per);
            for &k in idx {
                out.extend_from_slice(&v[k * per..(k + 1) * per]);
            }
            out
        }
        let store = match &self.store {
            Store::U8(v) => Store::U8(pick(v, idx, per)),
            Store::U16(v) => Store::U16(pick(v, idx, per)),
            Store::F32(v) => Store::F32(pick(v, idx, per)),
        };
        Ok(Stack {
            n: idx.len(),
            store,
            ..self.clone_layout()
        })
    }

    fn clone_layout(&self) -> Stack {
        Stack {
            n: self.n,
            h: self.h,
            w: self.w,
            c: self.c,
            store: Store::U8(Vec::new()),
            mask: self.mask.clone(),
            row_start: self.row_start.clone(),
            index: self.index.clone(),
            unread: self.unread,
        }
    }

    /// The stack of only the pixels of `mask` (a stack already packed keeps
    /// the pixels of its mask that `mask` also holds).
    ///
    /// # Errors
    /// [`Error::Shape`] for a mask of another size, or one that holds a
    /// pixel a packed stack does not store.
    pub fn pack(&self, mask: &Array2<bool>) -> Result<Stack> {
        crate::check::mask(Some(&mask.view()), self.h, self.w, "the images'")?;
        if let Some(old) = &self.mask
            && old.iter().zip(mask.iter()).any(|(&o, &m)| m && !o)
        {
            return Err(Error::shape(
                "mask",
                "pixels the stack stores (inside its own mask)",
                "pixels outside the mask the stack was read with",
            ));
        }
        let c = self.c;
        let keep: Vec<usize> = (0..self.h)
            .flat_map(|r| (0..self.w).map(move |col| (r, col)))
            .filter(|&(r, col)| mask[[r, col]])
            .map(|(r, col)| self.stored_index(r, col).unwrap_or(usize::MAX))
            .collect();
        let per = self.pixels() * c;
        fn pick<T: Copy>(v: &[T], keep: &[usize], n: usize, per: usize, c: usize) -> Vec<T> {
            let mut out = Vec::with_capacity(n * keep.len() * c);
            for k in 0..n {
                let img = &v[k * per..(k + 1) * per];
                for &i in keep {
                    out.extend_from_slice(&img[i * c..(i + 1) * c]);
                }
            }
            out
        }
        let store = match &self.store {
            Store::U8(v) => Store::U8(pick(v, &keep, self.n, per, c)),
            Store::U16(v) => Store::U16(pick(v, &keep, self.n, per, c)),
            Store::F32(v) => Store::F32(pick(v, &keep, self.n, per, c)),
        };
        Stack::new_packed(self.n, c, mask.clone(), store)
    }

    /// The stored index of pixel `(r, col)`.
    fn stored_index(&self, r: usize, col: usize) -> Option<usize> {
        if self.mask.is_some() {
            let i = self.index[r * self.w + col];
            (i != u32::MAX).then_some(i as usize)
        } else {
            Some(r * self.w + col)
        }
    }

    /// The images as a float array `(n, h, w, c)` (0 outside a packed
    /// stack's mask).
    ///
    /// # Errors
    /// [`Error::TooLarge`] when the array does not fit the memory limit.
    pub fn to_array(&self) -> Result<Array4<f32>> {
        let mut out: Array4<f32> =
            crate::limits::try_zeros("images", (self.n, self.h, self.w, self.c))?;
        fn fill<T: Sample>(s: &Stack, v: &[T], out: &mut Array4<f32>) {
            let (c, per) = (s.c, s.pixels() * s.c);
            for (k, mut img) in out.outer_iter_mut().enumerate() {
                let src = &v[k * per..(k + 1) * per];
                let Some(dst) = img.as_slice_mut() else {
                    continue;
                };
                match &s.mask {
                    None => {
                        for (d, &x) in dst.iter_mut().zip(src) {
                            *d = x.unit();
                        }
                    }
                    Some(m) => {
                        let inside = m.iter().enumerate().filter(|(_, v)| **v);
                        for ((p, _), px) in inside.zip(src.chunks_exact(c)) {
                            for (d, &x) in dst[p * c..(p + 1) * c].iter_mut().zip(px) {
                                *d = x.unit();
                            }
                        }
                    }
                }
            }
        }
        match &self.store {
            Store::U8(v) => fill(self, v, &mut out),
            Store::U16(v) => fill(self, v, &mut out),
            Store::F32(v) => fill(self, v, &mut out),
        }
        Ok(out)
    }

    /// Keeps one channel when every pixel of every image has equal channels
    /// (grey stored as RGB); returns whether it did.
    pub fn squeeze_grey(&mut self) -> bool {
        if self.c != 3 {
            return false;
        }
        fn squeeze<T: Copy + PartialEq>(v: &mut Vec<T>) -> bool {
            if !v.chunks_exact(3).all(|p| p[0] == p[1] && p[0] == p[2]) {
                return false;
            }
            let m = v.len() / 3;
            for i in 0..m {
                v[i] = v[3 * i];
            }
            v.truncate(m);
            v.shrink_to_fit();
            true
        }
        let done = match &mut self.store {
            Store::U8(v) => squeeze(v),
            Store::U16(v) => squeeze(v),
            Store::F32(v) => squeeze(v),
        };
        if done {
            self.c = 1;
        }
        done
    }
}

fn check_channels(c: usize) -> Result<()> {
    if c != 1 && c != 3 {
        return Err(Error::shape(
            "images",
            "1 (grey) or 3 (RGB) channels",
            format!("{c} channels"),
        ));
    }
    Ok(())
}

/// Row offsets and the per-pixel stored index of a mask.
fn packing(mask: &Array2<bool>) -> (Vec<usize>, Vec<u32>) {
    let (h, w) = mask.dim();
    let mut row_start = Vec::with_capacity(h + 1);
    let mut index = vec![u32::MAX; h * w];
    let mut p = 0usize;
    for r in 0..h {
        row_start.push(p);
        for col in 0..w {
            if mask[[r, col]] {
                index[r * w + col] = p as u32;
                p += 1;
            }
        }
    }
    row_start.push(p);
    (row_start, index)
}

impl Source for Stack {
    fn dims(&self) -> (usize, usize, usize, usize) {
        self.dim()
    }

    fn row(&self, k: usize, r: usize) -> Row<'_> {
        let base = k * self.pixels();
        let (a, b) = (self.row_start[r], self.row_start[r + 1]);
        self.store.slice((base + a) * self.c..(base + b) * self.c)
    }

    fn rows(&self, k: usize, r0: usize, r1: usize) -> Option<Row<'_>> {
        let base = k * self.pixels();
        let (a, b) = (*self.row_start.get(r0)?, *self.row_start.get(r1)?);
        Some(self.store.slice((base + a) * self.c..(base + b) * self.c))
    }

    fn packed(&self) -> Option<&Array2<bool>> {
        self.mask.as_ref()
    }

    fn value(&self, k: usize, r: usize, col: usize, ch: usize) -> f32 {
        match self.stored_index(r, col) {
            Some(i) => self.store.get((k * self.pixels() + i) * self.c + ch),
            None => 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn sample() -> Stack {
        let v: Vec<u16> = (0..2 * 3 * 4 * 3).map(|i| (i * 1000) as u16).collect();
        Stack::new((2, 3, 4, 3), Store::U16(v)).unwrap()
    }

    #[test]
    fn packing_keeps_values_and_order() {
        let s = sample();
        let mask = Array2::from_shape_fn((3, 4), |(r, c)| (r + c) % 2 == 0);
        let p = s.pack(&mask).unwrap();
        assert_eq!(p.pixels(), 6);
        assert_eq!(p.nbytes(), 2 * 6 * 3 * 2);
        let full = s.to_array().unwrap();
        let packed = p.to_array().unwrap();
        for ((k, r, c, ch), &v) in full.indexed_iter() {
            let want = if mask[[r, c]] { v } else { 0.0 };
            assert_eq!(packed[[k, r, c, ch]], want);
            assert_eq!(p.value(k, r, c, ch), want);
            assert_eq!(s.value(k, r, c, ch), v);
        }
        // Row 1 holds columns 1 and 3.
        match p.row(1, 1) {
            Row::U16(sl) => {
                assert_eq!(sl.len(), 6);
                assert_eq!(f32::from(sl[0]) / 65535.0, full[[1, 1, 1, 0]]);
                assert_eq!(f32::from(sl[3]) / 65535.0, full[[1, 1, 3, 0]]);
            }
            other => panic!("{other:?}"),
        }
        // Repacking with a subset works, with a superset does not.
        let fewer = Array2::from_shape_fn((3, 4), |(r, c)| r == 0 && c == 0);
        assert_eq!(p.pack(&fewer).unwrap().pixels(), 1);
        let all = Array2::from_elem((3, 4), true);
        assert!(p.pack(&all).is_err());
    }

    #[test]
    fn select_and_squeeze() {
        let s = sample();
        let t = s.select(&[1, 0, 1]).unwrap();
        assert_eq!(t.dim().0, 3);
        assert_eq!(t.value(0, 2, 3, 1), s.value(1, 2, 3, 1));
        assert_eq!(t.value(1, 2, 3, 1), s.value(0, 2, 3, 1));
        assert!(s.select(&[2]).is_err());
        let mut colour = s.clone();
        assert!(!colour.squeeze_grey());
        let grey: Vec<u8> = (0..2 * 2 * 2).flat_map(|i| [i as u8; 3]).collect();
        let mut g = Stack::new((2, 2, 2, 3), Store::U8(grey)).unwrap();
        assert!(g.squeeze_grey());
        assert_eq!(g.dim(), (2, 2, 2, 1));
        assert_eq!(g.value(1, 1, 1, 0), 7.0 / 255.0);
    }

    #[test]
    fn shape_errors() {
        assert!(Stack::new((1, 2, 2, 3), Store::U8(vec![0; 11])).is_err());
        assert!(Stack::new((1, 2, 2, 2), Store::U8(vec![0; 8])).is_err());
        let m = Array2::from_elem((2, 2), true);
        assert!(Stack::new_packed(1, 1, m, Store::F32(vec![0.0; 3])).is_err());
    }
}
