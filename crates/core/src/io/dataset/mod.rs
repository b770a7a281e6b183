//! Photometric-stereo datasets on disk: the generic layout, DiLiGenT, the
//! UvA exercise sets and Yale Face B.
//!
//! | layout | recognised by | lights |
//! |---|---|---|
//! | `generic` | `lights.txt` | `<file> <x> <y> <z> [e \| r g b]` per line |
//! | `diligent` | `filenames.txt` + `light_directions.txt` | rows `x y z`, `light_intensities.txt` rows `r g b` |
//! | `exercise` | `<Name>_<X>_<Y>.png` | `normalise([X, Y, z])`, z = 0.5 by default |
//! | `yale` | `<subject>_P00A<±aaa>E<±ee>.pgm` | `[-cos e sin a, sin e, cos e cos a]` |

mod diligent;
mod exercise;
mod generic;
mod yale;

pub use diligent::{parse_filenames, parse_rows_of_three};
pub use exercise::{exercise_light, exercise_object};
pub use generic::{GenericLights, parse_lights_txt};
pub use yale::{yale_angles, yale_subject};

use crate::error::{Error, Result};
use crate::io::image::ReadOptions;
use crate::io::write::{atomic_write, write_exr, write_png};
use crate::photometric::{Lights, Stack, Store};
use ndarray::{Array2, Array3, Array4, ArrayView2, ArrayView3, ArrayView4, Axis};
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// The exercise's light elevation: `normalise([X, Y, 0.5])`.
pub const EXERCISE_LIGHT_Z: f64 = 0.5;

/// File extensions read as images.
const IMAGE_EXTENSIONS: [&str; 11] = [
    "png", "jpg", "jpeg", "pgm", "ppm", "pnm", "pbm", "tif", "tiff", "tga", "exr",
];

/// A dataset layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Layout {
    /// Images plus `lights.txt`.
    Generic,
    /// The DiLiGenT benchmark's folders.
    Diligent,
    /// The UvA exercise sets, lights in the file names.
    Exercise,
    /// Yale Face Database B, lights in the file names.
    Yale,
}

named_enum!(Layout, "layout", "layout", {
    Generic => "generic",
    Diligent => "diligent",
    Exercise => "exercise" | "uva",
    Yale => "yale" | "yaleb",
});

impl Layout {
    /// The grey clip level of the layout's own evaluation recipe
    /// ([`crate::photometric::SolveOptions::clip`]): 1 for DiLiGenT (the
    /// benchmark's official least-squares baseline clips the grey at 1 after
    /// dividing by the light intensities), none for the others.
    pub fn default_clip(self) -> Option<f32> {
        match self {
            Layout::Diligent => Some(1.0),
            _ => None,
        }
    }
}

/// Options of [`load_dataset`].
#[derive(Debug, Clone, PartialEq)]
pub struct LoadOptions {
    /// Force a layout; `None` detects it.
    pub layout: Option<Layout>,
    /// A lights file in the generic `lights.txt` format for a folder of any
    /// layout (the folder's own lights, if any, are not read). Its names are
    /// matched to the folder's images by name, or else by the number in the
    /// name (`chrome.3.tga` gives the light of `cat.3.tga`), so the file
    /// `photoform calibrate` writes for the sphere applies to the objects.
    pub lights: Option<PathBuf>,
    /// Decode sRGB to linear (off: values as stored).
    pub srgb: bool,
    /// z of the exercise's light `[X, Y, z]`.
    pub light_z: f64,
    /// Yale B: subtract the ambient image and clip at 0.
    pub subtract_ambient: bool,
    /// Ground-truth normal maps are y-down (DirectX).
    pub directx: bool,
    /// The mask to read: the folder's own (`mask.png` or `<name>.mask.<ext>`),
    /// none, or a file.
    pub mask: MaskChoice,
    /// Keep only the mask's pixels of the images in memory (what a solve
    /// needs): the DiLiGenT ball then holds 9 MB instead of 180 MB.
    pub pack: bool,
    /// Read everything but the images' pixels (their headers are checked):
    /// [`Dataset::images`] is then [`Stack::unread`], and
    /// [`Dataset::files`] says where they are, for a banded solve
    /// ([`crate::io::StagedStack`]).
    pub skip_images: bool,
}

/// Which mask [`load_dataset`] reads.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum MaskChoice {
    /// The folder's own mask, if it has one.
    #[default]
    Dataset,
    /// No mask.
    Ignore,
    /// This file (any image; a pixel is inside where any channel is > 0).
    File(PathBuf),
}

impl Default for LoadOptions {
    fn default() -> Self {
        LoadOptions {
            layout: None,
            lights: None,
            srgb: false,
            light_z: EXERCISE_LIGHT_Z,
            subtract_ambient: true,
            directx: false,
            mask: MaskChoice::Dataset,
            pack: false,
            skip_images: false,
        }
    }
}

impl LoadOptions {
    /// Checks the options once, before any dataset is read: `light_z`
    /// finite and positive.
    ///
    /// # Errors
    /// [`Error::Parameter`] naming the option and value.
    pub fn check(&self) -> Result<()> {
        if !(self.light_z.is_finite() && self.light_z > 0.0) {
            return Err(Error::parameter(
                "light_z",
                format!("{}: expected a positive number", self.light_z),
            ));
        }
        Ok(())
    }
}

/// A loaded dataset.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// The folder's name.
    pub name: String,
    /// The folder.
    pub path: PathBuf,
    /// Its layout.
    pub layout: Layout,
    /// `(n, h, w, c)` linear images; grey sets stored as RGB are read with c = 1.
    pub images: Stack,
    /// The image file names, in the order of `images` and the lights.
    pub names: Vec<String>,
    /// Directions and intensities.
    pub lights: Lights,
    /// The object mask, if the dataset has one.
    pub mask: Option<Array2<bool>>,
    /// Ground-truth normals `(h, w, 3)`, NaN where unknown.
    pub normals_gt: Option<Array3<f32>>,
    /// Bits per sample of the image files (8, 16, 32).
    pub bits: u8,
    /// The image files, in the order of the stack.
    pub files: Vec<PathBuf>,
}

impl Dataset {
    /// `(h, w)`.
    pub fn size(&self) -> (usize, usize) {
        let (_, h, w, _) = self.images.dim();
        (h, w)
    }
}

pub(super) fn is_image(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| IMAGE_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
}

pub(super) fn list_files(dir: &Path) -> Result<Vec<String>> {
    let rd = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut names = Vec::new();
    for entry in rd {
        let entry = entry.map_err(|e| Error::io(dir, e))?;
        // Symbolic links to files count (a dataset assembled from links).
        let file = entry.file_type().is_ok_and(|t| t.is_file())
            || entry.file_type().is_ok_and(|t| t.is_symlink()) && entry.path().is_file();
        if file {
            names.push(entry.file_name().to_string_lossy().into_owned());
        }
    }
    names.sort();
    Ok(names)
}

/// The mask of a folder: `mask.png`, or else the one image named
/// `mask.<ext>` or `<name>.mask.<ext>` (as in the UW capture, `cat.mask.tga`).
///
/// # Errors
/// [`Error::Io`] if the folder cannot be listed; [`Error::Dataset`] if
/// several files qualify.
pub fn find_mask(dir: &Path) -> Result<Option<PathBuf>> {
    if dir.join("mask.png").is_file() {
        return Ok(Some(dir.join("mask.png")));
    }
    if !dir.is_dir() {
        return Ok(None);
    }
    let found: Vec<String> = list_files(dir)?
        .into_iter()
        .filter(|f| {
            let l = f.to_ascii_lowercase();
            is_image(Path::new(f)) && (l.starts_with("mask.") || l.contains(".mask."))
        })
        .collect();
    match found.len() {
        0 => Ok(None),
        1 => Ok(Some(dir.join(&found[0]))),
        _ => Err(Error::dataset(
            dir,
            format!(
                "{} mask files: {}; keep one (or name one with --mask FILE)",
                found.len(),
                shortlist(&found)
            ),
        )),
    }
}

/// The images of a folder's stack (masks and ground truth left out), in
/// natural order ([`natural_cmp`]: `x.2.tga` before `x.10.tga`).
///
/// # Errors
/// [`Error::Io`] if the folder cannot be listed; [`Error::Dataset`] if it
/// holds no image.
pub fn stack_files(dir: &Path) -> Result<Vec<String>> {
    let mut names: Vec<String> = list_files(dir)?
        .into_iter()
        .filter(|f| is_image(Path::new(f)) && !is_side_file(f))
        .collect();
    if names.is_empty() {
        return Err(Error::dataset(dir, "holds no images"));
    }
    names.sort_by(|a, b| natural_cmp(a, b));
    Ok(names)
}

/// The number in an image's name: the last run of digits before the
/// extension (`cat.3.tga` -> 3, `img_012.png` -> 12).
pub fn image_number(name: &str) -> Option<u64> {
    let stem = Path::new(name).file_stem()?.to_str()?;
    let end = stem.rfind(|c: char| c.is_ascii_digit())? + 1;
    let start = stem[..end]
        .rfind(|c: char| !c.is_ascii_digit())
        .map_or(0, |i| i + 1);
    stem[start..end].parse().ok()
}

/// Orders names as a person would: runs of digits by their value
/// (`chrome.2.tga` before `chrome.10.tga`), the rest by character.
pub fn natural_cmp(a: &str, b: &str) -> std::cmp::Ordering {
    let (mut x, mut y) = (a.as_bytes(), b.as_bytes());
    loop {
        match (x.first(), y.first()) {
            (None, None) => return a.cmp(b),
            (None, _) => return std::cmp::Ordering::Less,
            (_, None) => return std::cmp::Ordering::Greater,
            (Some(p), Some(q)) if p.is_ascii_digit() && q.is_ascii_digit() => {
                let dx = x.iter().take_while(|c| c.is_ascii_digit()).count();
                let dy = y.iter().take_while(|c| c.is_ascii_digit()).count();
                let trim = |d: &[u8]| -> usize { d.iter().take_while(|&&c| c == b'0').count() };
                let (nx, ny) = (&x[trim(&x[..dx])..dx], &y[trim(&y[..dy])..dy]);
                let o = nx.len().cmp(&ny.len()).then(nx.cmp(ny));
                if o != std::cmp::Ordering::Equal {
                    return o;
                }
                x = &x[dx..];
                y = &y[dy..];
            }
            (Some(p), Some(q)) => {
                if p != q {
                    return p.cmp(q);
                }
                x = &x[1..];
                y = &y[1..];
            }
        }
    }
}

/// A mask or ground truth beside the images, not an image of the stack.
pub(super) fn is_side_file(name: &str) -> bool {
    let lower = name.to_ascii_lowercase();
    lower.starts_with("mask.") || lower.starts_with("normals_gt.") || lower.contains(".mask.")
}

/// The checks of a layout with the lights in the file names: no name that
/// does not parse (`bad`, described by `form`), and one `kind` (object,
/// subject) per folder (`groups`: kind -> images).
pub(super) fn check_names(
    dir: &Path,
    bad: &[String],
    form: &str,
    groups: &std::collections::BTreeMap<String, usize>,
    kind: &str,
) -> Result<()> {
    if !bad.is_empty() {
        return Err(Error::dataset(
            dir,
            format!(
                "{} image(s) whose names do not parse as {form}: {}",
                bad.len(),
                shortlist(bad)
            ),
        ));
    }
    if groups.len() > 1 {
        let list: Vec<String> = groups
            .iter()
            .map(|(o, n)| format!("{o} ({n} images)"))
            .collect();
        return Err(Error::dataset(
            dir,
            format!(
                "images of {} {kind}s in one folder: {}; put each {kind} in its own folder",
                groups.len(),
                list.join(", ")
            ),
        ));
    }
    Ok(())
}

/// Up to five names, then a count.
pub(super) fn shortlist(names: &[String]) -> String {
    let mut s = names.iter().take(5).cloned().collect::<Vec<_>>().join(", ");
    if names.len() > 5 {
        s += &format!(" and {} more", names.len() - 5);
    }
    s
}

/// Detects the layout of `dir`.
///
/// # Errors
/// [`Error::Io`] if it cannot be listed, [`Error::Dataset`] if it is empty
/// or matches no layout.
pub fn detect_layout(dir: &Path) -> Result<Layout> {
    if !dir.is_dir() {
        return Err(if dir.exists() {
            Error::dataset(dir, "not a folder")
        } else {
            Error::io(
                dir,
                std::io::Error::new(std::io::ErrorKind::NotFound, "no such folder"),
            )
        });
    }
    let files = list_files(dir)?;
    if files.is_empty() {
        return Err(Error::dataset(
            dir,
            "the folder is empty: no images and no lights.txt",
        ));
    }
    layout_of_names(&files).ok_or_else(|| {
        Error::dataset(
            dir,
            "no dataset layout matches: expected lights.txt (generic), filenames.txt with light_directions.txt (DiLiGenT), \
             <Name>_<X>_<Y>.png (exercise) or <subject>_P00A<az>E<el>.pgm (Yale B); \
             for images without lights, pass a lights file (--lights FILE; `photoform calibrate` writes one from a chrome sphere)",
        )
    })
}

/// The layout a folder holding the files `names` is in, if any:
/// `lights.txt` (generic), then `filenames.txt` with `light_directions.txt`
/// (DiLiGenT), then any Yale B name, then any exercise name.
pub fn layout_of_names(names: &[String]) -> Option<Layout> {
    let has = |n: &str| names.iter().any(|f| f == n);
    if has("lights.txt") {
        Some(Layout::Generic)
    } else if has("filenames.txt") && has("light_directions.txt") {
        Some(Layout::Diligent)
    } else if names.iter().any(|f| yale_angles(f).is_some()) {
        Some(Layout::Yale)
    } else if names.iter().any(|f| exercise_light(f).is_some()) {
        Some(Layout::Exercise)
    } else {
        None
    }
}

/// Loads the dataset in `dir`.
///
/// Everything that can be checked before decoding the images (the light
/// files, counts, coplanarity) is checked first.
///
/// # Errors
/// [`Error::Dataset`] naming the file (and line) at fault; [`Error::Io`] or
/// [`Error::Format`] for an image that cannot be read; [`Error::Shape`] for
/// images, masks or ground truth of different sizes.
pub fn load_dataset(dir: &Path, opts: &LoadOptions) -> Result<Dataset> {
    opts.check()?;
    let layout = match opts.layout {
        _ if opts.lights.is_some() => {
            if !dir.is_dir() {
                detect_layout(dir)?;
            }
            Layout::Generic
        }
        Some(l) => {
            if !dir.is_dir() {
                detect_layout(dir)?;
            }
            l
        }
        None => detect_layout(dir)?,
    };
    let read = ReadOptions { srgb: opts.srgb };
    let name = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| dir.display().to_string());
    let mut ds = match layout {
        Layout::Generic => generic::load(dir, &read, opts)?,
        Layout::Diligent => diligent::load(dir, &read, opts)?,
        Layout::Exercise => exercise::load(dir, &read, opts)?,
        Layout::Yale => yale::load(dir, &read, opts)?,
    };
    ds.name = name;
    ds.path = dir.to_path_buf();
    ds.files = ds.names.iter().map(|n| dir.join(n)).collect();
    ds.layout = layout;
    let (h, w) = ds.size();
    let mask_file = find_mask(dir)?.unwrap_or_else(|| dir.join("mask.png"));
    if let Some(m) = &ds.mask
        && m.dim() != (h, w)
    {
        return Err(Error::shape(
            format!("mask {}", mask_file.display()),
            format!("the images' size {w}x{h}"),
            format!("{}x{}", m.ncols(), m.nrows()),
        ));
    }
    if let Some(m) = &ds.mask
        && !m.iter().any(|&v| v)
    {
        return Err(Error::dataset(
            mask_file,
            "the mask is empty (no pixel > 0)",
        ));
    }
    if let Some(n) = &ds.normals_gt
        && (n.dim().0, n.dim().1) != (h, w)
    {
        return Err(Error::shape(
            "ground-truth normals",
            format!("the images' size {w}x{h}"),
            format!("{}x{}", n.dim().1, n.dim().0),
        ));
    }
    Ok(ds)
}

pub(super) fn empty(
    layout: Layout,
    lights: Lights,
    images: Stack,
    names: Vec<String>,
    bits: u8,
) -> Dataset {
    Dataset {
        name: String::new(),
        path: PathBuf::new(),
        layout,
        images,
        names,
        lights,
        mask: None,
        normals_gt: None,
        bits,
        files: Vec::new(),
    }
}

/// Parses a whitespace-separated number with file and line context.
pub(super) fn number(tok: &str, file: &Path, line: usize) -> Result<f64> {
    tok.parse::<f64>()
        .map_err(|_| Error::dataset(file, format!("line {line}: {tok:?} is not a number")))
}

pub(super) fn check_direction(d: [f64; 3], file: &Path, line: usize) -> Result<()> {
    if d.iter().any(|v| !v.is_finite()) {
        return Err(Error::dataset(
            file,
            format!("line {line}: light direction {d:?} is not finite"),
        ));
    }
    if d.iter().all(|&v| v == 0.0) {
        return Err(Error::dataset(
            file,
            format!("line {line}: light direction is zero"),
        ));
    }
    Ok(())
}

pub(super) fn lights_with_context(dirs: &[[f64; 3]], file: &Path) -> Result<Lights> {
    Lights::new(dirs).map_err(|e| match e {
        Error::Lights(m) => Error::dataset(file, m),
        other => other,
    })
}

pub(super) use crate::io::read_text;

/// Data lines of a text file: `(line number, fields)`, `#` comments and blank lines skipped.
/// A leading byte-order mark (as Windows editors write) is ignored.
pub(super) fn data_lines(text: &str) -> impl Iterator<Item = (usize, Vec<&str>)> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    text.lines().enumerate().filter_map(|(i, l)| {
        let l = l.split('#').next().unwrap_or("").trim();
        (!l.is_empty()).then(|| (i + 1, l.split_whitespace().collect()))
    })
}

/// The mask `opts` asks for and its file, checked against the first
/// image's header (size, not empty) before anything is decoded.
pub(super) fn dataset_mask(
    dir: &Path,
    first_image: &Path,
    opts: &LoadOptions,
) -> Result<Option<Array2<bool>>> {
    let file = match &opts.mask {
        MaskChoice::Ignore => return Ok(None),
        MaskChoice::File(f) => f.clone(),
        MaskChoice::Dataset => match find_mask(dir)? {
            Some(f) => f,
            None => return Ok(None),
        },
    };
    let m = crate::io::image::read_mask(&file)?;
    let info = crate::io::image::read_image_info(first_image)?;
    if m.dim() != (info.height, info.width) {
        return Err(Error::shape(
            format!("mask {}", file.display()),
            format!("the images' size {}x{}", info.width, info.height),
            format!("{}x{}", m.ncols(), m.nrows()),
        ));
    }
    if !m.iter().any(|&v| v) {
        return Err(Error::dataset(file, "the mask is empty (no pixel > 0)"));
    }
    Ok(Some(m))
}

/// The images of a dataset and its mask, read as `opts` asks (packed to
/// the mask with [`LoadOptions::pack`]).
pub(super) fn read_images(
    dir: &Path,
    paths: &[PathBuf],
    read: &ReadOptions,
    opts: &LoadOptions,
) -> Result<(Stack, u8, Option<Array2<bool>>)> {
    let mask = match paths.first() {
        Some(first) => dataset_mask(dir, first, opts)?,
        None => None,
    };
    if opts.skip_images {
        let head = StackHeader::read(paths, read)?;
        let dims = (paths.len(), head.height, head.width, head.channels);
        return Ok((Stack::unread(dims), head.bits, mask));
    }
    let (stack, bits) = read_stack(paths, read, mask.as_ref().filter(|_| opts.pack))?;
    Ok((stack, bits, mask))
}

/// Decodes `paths` in parallel into one float `(n, h, w, c)` array (see
/// [`read_stack`], which keeps the stored precision).
///
/// # Errors
/// As [`read_stack`].
pub fn load_stack(paths: &[PathBuf], read: &ReadOptions) -> Result<(Array4<f32>, u8)> {
    let (stack, bits) = read_stack(paths, read, None)?;
    Ok((stack.to_array()?, bits))
}

/// Decodes `paths` in parallel into one [`Stack`] at the files' precision
/// (8-bit stays `u8`, 16-bit `u16`, a mix of the two `u16`; float files
/// and sRGB decoding give `f32`), holding only the pixels of `mask` if one
/// is given. Each image is decoded once and copied into place, so the peak
/// is the stack plus one decoded image per worker thread.
///
/// Images whose channels are all equal (grey stored as RGB) are kept with
/// one channel if every image of the stack is grey.
///
/// # Errors
/// The first unreadable file (in order); [`Error::Shape`] naming the first
/// image whose size differs from the first image's (from the headers,
/// before anything is decoded), or a mask of another size;
/// [`Error::TooLarge`] when the stack does not fit the memory limit.
pub fn read_stack(
    paths: &[PathBuf],
    read: &ReadOptions,
    mask: Option<&Array2<bool>>,
) -> Result<(Stack, u8)> {
    let head = StackHeader::read(paths, read)?;
    let (h, w, c) = (head.height, head.width, head.channels);
    crate::check::mask(mask.map(|m| m.view()).as_ref(), h, w, "the images'")?;
    let n = paths.len();
    let keep: Option<Vec<usize>> = mask.map(|m| {
        m.iter()
            .enumerate()
            .filter(|(_, v)| **v)
            .map(|(i, _)| i)
            .collect()
    });
    let p = keep.as_ref().map_or(h * w, Vec::len);
    let stack_bytes = crate::limits::bytes_of(&[n, p, c], head.sample_bytes);
    crate::limits::check_memory(
        &format!("the stack of {n} images"),
        stack_bytes + head.decoding_bytes,
    )?;
    fn fill<D: crate::photometric::Sample>(
        paths: &[PathBuf],
        read: &ReadOptions,
        head: &StackHeader,
        keep: Option<&[usize]>,
        per: usize,
    ) -> Result<Store> {
        let what = format!("the stack of {} images", paths.len());
        let mut v = crate::limits::try_vec(&what, paths.len() * per, D::default())?;
        let results: Vec<Result<()>> = v
            .par_chunks_mut(per.max(1))
            .enumerate()
            .map(|(k, dst)| head.decode_into::<D>(paths, k, read, dst, keep))
            .collect();
        // The first error in the images' order.
        results.into_iter().collect::<Result<()>>()?;
        Ok(D::store(v))
    }
    let per = p * c;
    let keep = keep.as_deref();
    let store = match head.sample_bytes {
        1 => fill::<u8>(paths, read, &head, keep, per)?,
        2 => fill::<u16>(paths, read, &head, keep, per)?,
        _ => fill::<f32>(paths, read, &head, keep, per)?,
    };
    let mut stack = match mask {
        Some(m) => Stack::new_packed(n, c, m.clone(), store)?,
        None => Stack::new((n, h, w, c), store)?,
    };
    stack.squeeze_grey();
    Ok((stack, head.bits))
}

/// What the headers of a stack's files say, checked before any pixel is
/// decoded: one size, the channels (3 if any file has colour), the bits
/// (the widest file's), and the stored sample type.
pub(crate) struct StackHeader {
    pub(crate) width: usize,
    pub(crate) height: usize,
    pub(crate) channels: usize,
    pub(crate) bits: u8,
    /// Bytes per stored sample: 1 (all 8-bit), 2 (16-bit or mixed), 4
    /// (float files, or sRGB decoding).
    pub(crate) sample_bytes: usize,
    /// The most that decoding holds at once: one file and its decoded
    /// image per worker thread (no more threads than images).
    pub(crate) decoding_bytes: u128,
}

impl StackHeader {
    /// Reads and checks the headers of `paths`.
    ///
    /// # Errors
    /// No paths, too many, an unreadable header, or images of different
    /// sizes (naming the first that differs).
    pub(crate) fn read(paths: &[PathBuf], read: &ReadOptions) -> Result<StackHeader> {
        if paths.is_empty() {
            return Err(Error::Empty("no images to read".into()));
        }
        if paths.len() > crate::limits::MAX_IMAGES {
            return Err(Error::TooLarge {
                what: "images".into(),
                message: format!(
                    "{} images; at most {} are read into one stack",
                    paths.len(),
                    crate::limits::MAX_IMAGES
                ),
            });
        }
        let infos: Vec<crate::io::image::ImageInfo> = paths
            .par_iter()
            .map(|p| crate::io::image::read_image_info(p))
            .collect::<Result<_>>()?;
        let (w, h) = (infos[0].width, infos[0].height);
        for (i, info) in infos.iter().enumerate() {
            check_size(&paths[i], &paths[0], (info.width, info.height), (w, h))?;
        }
        let bits = infos.iter().map(|i| i.bits).max().unwrap_or(8);
        let decoding_bytes = infos
            .iter()
            .map(|i| i.decoded_bytes() + 2 * i.native_bytes as u128)
            .max()
            .unwrap_or(0)
            * rayon::current_num_threads().min(paths.len()) as u128;
        Ok(StackHeader {
            width: w,
            height: h,
            channels: if infos.iter().any(|i| i.channels == 3) {
                3
            } else {
                1
            },
            bits,
            sample_bytes: match (read.srgb, bits) {
                (false, 8) => 1,
                (false, 16) => 2,
                _ => 4,
            },
            decoding_bytes,
        })
    }

    /// Decodes image `k` into `dst`, its share of the stack (all pixels,
    /// or those of `keep`): 8- and 16-bit PNGs row by row straight into it
    /// (see [`crate::io::png_rows`]), anything else through [`Self::decode`].
    ///
    /// # Errors
    /// As [`Self::decode`].
    pub(crate) fn decode_into<D: crate::photometric::Sample>(
        &self,
        paths: &[PathBuf],
        k: usize,
        read: &ReadOptions,
        dst: &mut [D],
        keep: Option<&[usize]>,
    ) -> Result<()> {
        let path = &paths[k];
        let (src, cs) = if read.srgb {
            self.decode::<D>(paths, k, read)?
        } else {
            let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
            let size = (self.width, self.height);
            if crate::io::png_rows::stream_into(&bytes, size, self.channels, dst, keep).is_some() {
                return Ok(());
            }
            // As `decode`, from the bytes already read.
            crate::io::image::read_image_info(path)?;
            let img = crate::io::image::decode_native(&bytes, path, read)?;
            self.samples(paths, k, img)?
        };
        put(dst, &src, cs, self.channels, keep);
        Ok(())
    }

    /// Decodes image `k` as samples of type `D` and its channel count,
    /// checking its size against the headers'.
    ///
    /// # Errors
    /// The file's errors; a size or sample type other than the header's.
    pub(crate) fn decode<D: crate::photometric::Sample>(
        &self,
        paths: &[PathBuf],
        k: usize,
        read: &ReadOptions,
    ) -> Result<(Vec<D>, usize)> {
        let img = crate::io::image::read_image_native(&paths[k], read)?;
        self.samples(paths, k, img)
    }

    /// The samples of image `k`, decoded as `img`, as type `D`, and its
    /// channel count, checking its size against the headers'.
    fn samples<D: crate::photometric::Sample>(
        &self,
        paths: &[PathBuf],
        k: usize,
        img: crate::io::image::NativeImage,
    ) -> Result<(Vec<D>, usize)> {
        let size = (self.width, self.height);
        check_size(&paths[k], &paths[0], (img.width, img.height), size)?;
        let cs = img.channels;
        let v = D::from_native(img.samples).ok_or_else(|| {
            // The header promised fewer bits than the file holds.
            Error::format(
                &paths[k],
                "the decoded sample type differs from the header's",
            )
        })?;
        Ok((v, cs))
    }
}

/// Image `path` is `size`, as `first` is `want`.
fn check_size(path: &Path, first: &Path, size: (usize, usize), want: (usize, usize)) -> Result<()> {
    if size != want {
        return Err(Error::shape(
            format!("image {}", path.display()),
            format!("the size of {} ({}x{})", first.display(), want.0, want.1),
            format!("{}x{}", size.0, size.1),
        ));
    }
    Ok(())
}

/// Copies the decoded samples `src` (`cs` channels) into `dst` (`cd`
/// channels, a grey image replicated into a colour stack), all pixels or
/// only `keep`.
pub(crate) fn put<D: Copy>(dst: &mut [D], src: &[D], cs: usize, cd: usize, keep: Option<&[usize]>) {
    let at = |i: usize, ch: usize| src[i * cs + if cs == 1 { 0 } else { ch }];
    match keep {
        Some(keep) => {
            for (px, &i) in dst.chunks_exact_mut(cd).zip(keep) {
                for (ch, d) in px.iter_mut().enumerate() {
                    *d = at(i, ch);
                }
            }
        }
        None if cs == cd => dst.copy_from_slice(&src[..dst.len()]),
        None => {
            for (i, px) in dst.chunks_exact_mut(cd).enumerate() {
                for (ch, d) in px.iter_mut().enumerate() {
                    *d = at(i, ch);
                }
            }
        }
    }
}

/// Writes a dataset in the generic layout: one image per light (16-bit PNG,
/// or float EXR when `bits` is 32), `lights.txt`, and optionally `mask.png`
/// and `normals_gt.png` (16-bit, `(n + 1) / 2`, (0, 0, 0) outside the mask).
///
/// The files are written into `dir` (created if missing; files of the same
/// names are replaced, nothing else is touched). Write into a staging folder
/// and rename it if the dataset must appear complete or not at all.
///
/// # Errors
/// [`Error::Shape`] for inconsistent inputs, [`Error::Io`] for the files.
pub fn write_generic_dataset(
    dir: &Path,
    images: ArrayView4<'_, f32>,
    lights: &Lights,
    mask: Option<ArrayView2<'_, bool>>,
    normals_gt: Option<ArrayView3<'_, f32>>,
    bits: u8,
) -> Result<()> {
    let (n, h, w, _) = images.dim();
    if n != lights.len() {
        return Err(Error::shape(
            "lights",
            format!("{n} lights"),
            format!("{}", lights.len()),
        ));
    }
    if let Some(nrm) = normals_gt
        && nrm.dim() != (h, w, 3)
    {
        return Err(Error::shape(
            "normals_gt",
            format!("({h}, {w}, 3)"),
            format!("{:?}", nrm.shape()),
        ));
    }
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let ext = if bits == 32 { "exr" } else { "png" };
    let mut text =
        String::from("# photoform generic layout: <file> <x> <y> <z> [intensity | r g b]\n");
    let names: Vec<String> = (0..n).map(|k| format!("{:03}.{ext}", k + 1)).collect();
    for k in 0..n {
        let d = lights.directions()[k];
        text.push_str(&format!("{} {:.9} {:.9} {:.9}", names[k], d[0], d[1], d[2]));
        if let Some(e) = lights.intensities() {
            text.push_str(&format!(" {} {} {}", e[k][0], e[k][1], e[k][2]));
        }
        text.push('\n');
    }
    (0..n).into_par_iter().try_for_each(|k| {
        let p = dir.join(&names[k]);
        let img = images.index_axis(Axis(0), k);
        if bits == 32 {
            write_exr(&p, img, "Y")
        } else {
            write_png(&p, img, bits.max(8))
        }
    })?;
    let lp = dir.join("lights.txt");
    atomic_write(&lp, |t| {
        std::fs::write(t, &text).map_err(|e| Error::io(&lp, e))
    })?;
    if let Some(m) = mask {
        let img = m
            .mapv(|v| if v { 1.0f32 } else { 0.0 })
            .insert_axis(Axis(2));
        write_png(&dir.join("mask.png"), img.view(), 8)?;
    }
    if let Some(nrm) = normals_gt {
        let (enc, _) = crate::io::image::encode_normal_map(nrm, false);
        write_png(&dir.join("normals_gt.png"), enc.view(), 16)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_names() {
        assert_eq!(exercise_light("Sphere_-1.0_0.5.png"), Some((-1.0, 0.5)));
        assert_eq!(exercise_light("Monkey_0_0.png"), Some((0.0, 0.0)));
        assert_eq!(exercise_light("mask.png"), None);
        assert_eq!(exercise_light("Sphere_1_x.png"), None);
        assert_eq!(yale_angles("yaleB02_P00A+000E+00.pgm"), Some((0.0, 0.0)));
        assert_eq!(yale_angles("yaleB02_P00A-035E+40.pgm"), Some((-35.0, 40.0)));
        assert_eq!(yale_angles("yaleB02_P00_Ambient.pgm"), None);
        assert_eq!(yale_angles("yaleB02_P00A+000E+00.pgm.bad"), None);
    }

    #[test]
    fn layout_names() {
        for l in [
            Layout::Generic,
            Layout::Diligent,
            Layout::Exercise,
            Layout::Yale,
        ] {
            assert_eq!(l.name().parse::<Layout>().unwrap(), l);
        }
        assert!("x".parse::<Layout>().is_err());
    }
}
