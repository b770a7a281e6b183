//! Photometric-stereo datasets on disk: the generic layout, DiLiGenT, the
//! UvA exercise sets and Yale Face B.
//!
//! | layout | recognised by | lights |
//! |---|---|---|
//! | `generic` | `lights.txt` | `<file> <x> <y> <z> [e \| r g b]` per line |
//! | `diligent` | `filenames.txt` + `light_directions.txt` | rows `x y z`, `light_intensities.txt` rows `r g b` |
//! | `exercise` | `<Name>_<X>_<Y>.png` | `normalise([X, Y, z])`, z = 0.5 by default |
//! | `yale` | `<subject>_P00A<±aaa>E<±ee>.pgm` | `[-cos e sin a, sin e, cos e cos a]` |

use crate::error::{Error, Result};
use crate::io::image::{DecodedImage, ReadOptions, read_image, read_mask, read_normal_map};
use crate::io::mat::read_mat_variable;
use crate::io::write::{atomic_write, write_exr, write_png};
use crate::photometric::Lights;
use ndarray::{Array2, Array3, Array4, ArrayView2, ArrayView3, ArrayView4, Axis, s};
use rayon::prelude::*;
use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

/// The exercise's light elevation: `normalise([X, Y, 0.5])`.
pub const EXERCISE_LIGHT_Z: f64 = 0.5;

/// File extensions read as images.
const IMAGE_EXTENSIONS: [&str; 10] = [
    "png", "jpg", "jpeg", "pgm", "ppm", "pnm", "pbm", "tif", "tiff", "exr",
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

impl Layout {
    /// Canonical name.
    pub fn name(self) -> &'static str {
        match self {
            Layout::Generic => "generic",
            Layout::Diligent => "diligent",
            Layout::Exercise => "exercise",
            Layout::Yale => "yale",
        }
    }
}

impl fmt::Display for Layout {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Layout {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "generic" => Ok(Layout::Generic),
            "diligent" => Ok(Layout::Diligent),
            "exercise" | "uva" => Ok(Layout::Exercise),
            "yale" | "yaleb" => Ok(Layout::Yale),
            _ => Err(Error::parameter(
                "layout",
                format!("unknown layout {s:?}; expected auto, generic, diligent, exercise or yale"),
            )),
        }
    }
}

/// Options of [`load_dataset`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoadOptions {
    /// Force a layout; `None` detects it.
    pub layout: Option<Layout>,
    /// Decode sRGB to linear (off: values as stored).
    pub srgb: bool,
    /// z of the exercise's light `[X, Y, z]`.
    pub light_z: f64,
    /// Yale B: subtract the ambient image and clip at 0.
    pub subtract_ambient: bool,
    /// Ground-truth normal maps are y-down (DirectX).
    pub directx: bool,
}

impl Default for LoadOptions {
    fn default() -> Self {
        LoadOptions {
            layout: None,
            srgb: false,
            light_z: EXERCISE_LIGHT_Z,
            subtract_ambient: true,
            directx: false,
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
    pub images: Array4<f32>,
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
}

impl Dataset {
    /// `(h, w)`.
    pub fn size(&self) -> (usize, usize) {
        let (_, h, w, _) = self.images.dim();
        (h, w)
    }
}

fn is_image(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| IMAGE_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
}

fn list_files(dir: &Path) -> Result<Vec<String>> {
    let rd = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut names = Vec::new();
    for entry in rd {
        let entry = entry.map_err(|e| Error::io(dir, e))?;
        if entry.file_type().map(|t| t.is_file()).unwrap_or(false) {
            names.push(entry.file_name().to_string_lossy().into_owned());
        }
    }
    names.sort();
    Ok(names)
}

/// Exercise file names: `<Name>_<X>_<Y>.<ext>`.
fn exercise_light(name: &str) -> Option<(f64, f64)> {
    let path = Path::new(name);
    if !is_image(path) {
        return None;
    }
    let stem = path.file_stem()?.to_str()?;
    let mut parts = stem.rsplitn(3, '_');
    let y: f64 = parts.next()?.parse().ok()?;
    let x: f64 = parts.next()?.parse().ok()?;
    let prefix = parts.next()?;
    (!prefix.is_empty() && x.is_finite() && y.is_finite()).then_some((x, y))
}

/// The object of an exercise file name: `Sphere` of `Sphere_0.5_1.0.png`.
fn exercise_object(name: &str) -> String {
    let stem = Path::new(name)
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    stem.rsplitn(3, '_').nth(2).unwrap_or("").to_string()
}

/// The subject of a Yale B file name: `yaleB02` of `yaleB02_P00A+000E+00.pgm`.
fn yale_subject(name: &str) -> String {
    name.find("_P00").map_or(name, |i| &name[..i]).to_string()
}

/// A mask or ground truth beside the images, not an image of the stack.
fn is_side_file(name: &str) -> bool {
    let lower = name.to_ascii_lowercase();
    lower.starts_with("mask.") || lower.starts_with("normals_gt.") || lower.contains(".mask.")
}

/// Up to five names, then a count.
fn shortlist(names: &[String]) -> String {
    let mut s = names.iter().take(5).cloned().collect::<Vec<_>>().join(", ");
    if names.len() > 5 {
        s += &format!(" and {} more", names.len() - 5);
    }
    s
}

/// Yale B file names: `<subject>_P00A<±aaa>E<±ee>.pgm` -> (azimuth, elevation) in degrees.
fn yale_angles(name: &str) -> Option<(f64, f64)> {
    let lower = name.to_ascii_lowercase();
    if !lower.ends_with(".pgm") {
        return None;
    }
    let i = name.find("_P00A")? + 5;
    let rest = &name[i..name.len() - 4];
    let e = rest.find('E')?;
    let az: f64 = rest[..e].parse().ok()?;
    let el: f64 = rest[e + 1..].parse().ok()?;
    Some((az, el))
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
    if dir.join("lights.txt").is_file() {
        return Ok(Layout::Generic);
    }
    if dir.join("filenames.txt").is_file() && dir.join("light_directions.txt").is_file() {
        return Ok(Layout::Diligent);
    }
    let files = list_files(dir)?;
    if files.is_empty() {
        return Err(Error::dataset(
            dir,
            "the folder is empty: no images and no lights.txt",
        ));
    }
    if files.iter().any(|f| yale_angles(f).is_some()) {
        return Ok(Layout::Yale);
    }
    if files.iter().any(|f| exercise_light(f).is_some()) {
        return Ok(Layout::Exercise);
    }
    Err(Error::dataset(
        dir,
        "no dataset layout matches: expected lights.txt (generic), filenames.txt with light_directions.txt (DiLiGenT), \
         <Name>_<X>_<Y>.png (exercise) or <subject>_P00A<az>E<el>.pgm (Yale B)",
    ))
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
        Layout::Generic => load_generic(dir, &read, opts)?,
        Layout::Diligent => load_diligent(dir, &read)?,
        Layout::Exercise => load_exercise(dir, &read, opts)?,
        Layout::Yale => load_yale(dir, &read, opts)?,
    };
    ds.name = name;
    ds.path = dir.to_path_buf();
    ds.layout = layout;
    let (h, w) = ds.size();
    if let Some(m) = &ds.mask
        && m.dim() != (h, w)
    {
        return Err(Error::shape(
            format!("mask {}", ds.path.join("mask.png").display()),
            format!("the images' size {w}x{h}"),
            format!("{}x{}", m.ncols(), m.nrows()),
        ));
    }
    if let Some(m) = &ds.mask
        && !m.iter().any(|&v| v)
    {
        return Err(Error::dataset(
            ds.path.join("mask.png"),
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

fn empty(
    layout: Layout,
    lights: Lights,
    images: Array4<f32>,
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
    }
}

/// Parses a whitespace-separated number with file and line context.
fn number(tok: &str, file: &Path, line: usize) -> Result<f64> {
    tok.parse::<f64>()
        .map_err(|_| Error::dataset(file, format!("line {line}: {tok:?} is not a number")))
}

fn check_direction(d: [f64; 3], file: &Path, line: usize) -> Result<()> {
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

fn lights_with_context(dirs: &[[f64; 3]], file: &Path) -> Result<Lights> {
    Lights::new(dirs).map_err(|e| match e {
        Error::Lights(m) => Error::dataset(file, m),
        other => other,
    })
}

fn read_text(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|e| Error::io(path, e))
}

/// Data lines of a text file: `(line number, fields)`, `#` comments and blank lines skipped.
fn data_lines(text: &str) -> impl Iterator<Item = (usize, Vec<&str>)> {
    text.lines().enumerate().filter_map(|(i, l)| {
        let l = l.split('#').next().unwrap_or("").trim();
        (!l.is_empty()).then(|| (i + 1, l.split_whitespace().collect()))
    })
}

fn load_generic(dir: &Path, read: &ReadOptions, opts: &LoadOptions) -> Result<Dataset> {
    let file = dir.join("lights.txt");
    let text = read_text(&file)?;
    let (mut names, mut dirs, mut intens) = (Vec::new(), Vec::new(), Vec::new());
    for (line, f) in data_lines(&text) {
        if !matches!(f.len(), 4 | 5 | 7) {
            return Err(Error::dataset(
                &file,
                format!(
                    "line {line}: expected `<file> <x> <y> <z>` optionally followed by 1 or 3 intensities, got {} fields",
                    f.len()
                ),
            ));
        }
        let d = [
            number(f[1], &file, line)?,
            number(f[2], &file, line)?,
            number(f[3], &file, line)?,
        ];
        check_direction(d, &file, line)?;
        let e: Vec<f64> = f[4..]
            .iter()
            .map(|t| number(t, &file, line))
            .collect::<Result<_>>()?;
        if e.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
            return Err(Error::dataset(
                &file,
                format!("line {line}: intensity {e:?} must be finite and > 0"),
            ));
        }
        names.push(f[0].to_string());
        dirs.push(d);
        intens.push(e);
    }
    if names.is_empty() {
        return Err(Error::dataset(&file, "no lights listed"));
    }
    let mut lights = lights_with_context(&dirs, &file)?;
    let with_e = intens.iter().filter(|e| !e.is_empty()).count();
    if with_e > 0 {
        if with_e != intens.len() {
            return Err(Error::dataset(
                &file,
                "some lines give intensities and some do not",
            ));
        }
        lights = lights
            .with_intensities(&intens)
            .map_err(|e| Error::dataset(&file, e.to_string()))?;
    }
    // Every image in the folder must be listed (the mask and ground truth aside).
    let listed: std::collections::HashSet<&str> = names.iter().map(String::as_str).collect();
    let unlisted: Vec<String> = list_files(dir)?
        .into_iter()
        .filter(|f| {
            is_image(Path::new(f))
                && !f.starts_with("mask.")
                && !f.starts_with("normals_gt.")
                && !listed.contains(f.as_str())
        })
        .collect();
    if !unlisted.is_empty() {
        return Err(Error::dataset(
            &file,
            format!(
                "lists {} images but the folder holds {} more: {}",
                names.len(),
                unlisted.len(),
                unlisted.join(", ")
            ),
        ));
    }
    let paths: Vec<PathBuf> = names.iter().map(|n| dir.join(n)).collect();
    let (images, bits) = load_stack(&paths, read)?;
    let mut ds = empty(Layout::Generic, lights, images, names, bits);
    if dir.join("mask.png").is_file() {
        ds.mask = Some(read_mask(&dir.join("mask.png"))?);
    }
    for gt in ["normals_gt.exr", "normals_gt.png"] {
        if dir.join(gt).is_file() {
            ds.normals_gt = Some(read_normal_map(&dir.join(gt), opts.directx)?);
            break;
        }
    }
    Ok(ds)
}

fn rows_of_three(file: &Path) -> Result<Vec<[f64; 3]>> {
    let text = read_text(file)?;
    let mut out = Vec::new();
    for (line, f) in data_lines(&text) {
        if f.len() != 3 {
            return Err(Error::dataset(
                file,
                format!("line {line}: expected 3 numbers, got {}", f.len()),
            ));
        }
        out.push([
            number(f[0], file, line)?,
            number(f[1], file, line)?,
            number(f[2], file, line)?,
        ]);
    }
    Ok(out)
}

fn load_diligent(dir: &Path, read: &ReadOptions) -> Result<Dataset> {
    let names_file = dir.join("filenames.txt");
    let names: Vec<String> = read_text(&names_file)?
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .map(String::from)
        .collect();
    let dir_file = dir.join("light_directions.txt");
    let dirs = rows_of_three(&dir_file)?;
    if dirs.len() != names.len() {
        return Err(Error::dataset(
            &dir_file,
            format!(
                "{} light directions but filenames.txt lists {} images",
                dirs.len(),
                names.len()
            ),
        ));
    }
    for (i, d) in dirs.iter().enumerate() {
        check_direction(*d, &dir_file, i + 1)?;
    }
    let mut lights = lights_with_context(&dirs, &dir_file)?;
    let int_file = dir.join("light_intensities.txt");
    if int_file.is_file() {
        let e = rows_of_three(&int_file)?;
        if e.len() != names.len() {
            return Err(Error::dataset(
                &int_file,
                format!(
                    "{} intensities but filenames.txt lists {} images",
                    e.len(),
                    names.len()
                ),
            ));
        }
        let rows: Vec<Vec<f64>> = e.iter().map(|r| r.to_vec()).collect();
        lights = lights
            .with_intensities(&rows)
            .map_err(|e| Error::dataset(&int_file, e.to_string()))?;
    }
    let paths: Vec<PathBuf> = names.iter().map(|n| dir.join(n)).collect();
    let (images, bits) = load_stack(&paths, read)?;
    let mut ds = empty(Layout::Diligent, lights, images, names, bits);
    if dir.join("mask.png").is_file() {
        ds.mask = Some(read_mask(&dir.join("mask.png"))?);
    }
    let gt = dir.join("Normal_gt.mat");
    if gt.is_file() {
        let m = read_mat_variable(&gt, "Normal_gt")?;
        if m.dims.len() != 3 || m.dims[2] != 3 {
            return Err(Error::format(
                &gt,
                format!("Normal_gt has dimensions {:?}; expected h x w x 3", m.dims),
            ));
        }
        let (h, w) = (m.dims[0], m.dims[1]);
        let mut n = Array3::from_shape_fn((h, w, 3), |(r, c, ch)| m.at(&[r, c, ch]) as f32);
        for mut px in n.lanes_mut(Axis(2)) {
            let len = px.dot(&px).sqrt();
            if !(len > 0.5) {
                px.fill(f32::NAN);
            }
        }
        ds.normals_gt = Some(n);
    }
    Ok(ds)
}

fn load_exercise(dir: &Path, read: &ReadOptions, opts: &LoadOptions) -> Result<Dataset> {
    let mut entries: Vec<(String, f64, f64)> = Vec::new();
    let mut bad = Vec::new();
    let mut objects = std::collections::BTreeMap::<String, usize>::new();
    for f in list_files(dir)? {
        if !is_image(Path::new(&f)) || is_side_file(&f) {
            continue;
        }
        match exercise_light(&f) {
            Some((x, y)) => {
                *objects.entry(exercise_object(&f)).or_default() += 1;
                entries.push((f, x, y));
            }
            None => bad.push(f),
        }
    }
    if entries.is_empty() {
        return Err(Error::dataset(
            dir,
            "no <Name>_<X>_<Y> images (exercise layout)",
        ));
    }
    if !bad.is_empty() {
        return Err(Error::dataset(
            dir,
            format!(
                "{} image(s) whose names do not parse as <Name>_<X>_<Y> with numbers X and Y (exercise layout): {}",
                bad.len(),
                shortlist(&bad)
            ),
        ));
    }
    if objects.len() > 1 {
        let list: Vec<String> = objects
            .iter()
            .map(|(o, n)| format!("{o} ({n} images)"))
            .collect();
        return Err(Error::dataset(
            dir,
            format!(
                "images of {} objects in one folder: {}; put each object in its own folder",
                objects.len(),
                list.join(", ")
            ),
        ));
    }
    entries.sort_by(|a, b| a.0.cmp(&b.0));
    let dirs: Vec<[f64; 3]> = entries
        .iter()
        .map(|(_, x, y)| [*x, *y, opts.light_z])
        .collect();
    let lights = Lights::new(&dirs).map_err(|e| Error::dataset(dir, e.to_string()))?;
    let names: Vec<String> = entries.into_iter().map(|e| e.0).collect();
    let paths: Vec<PathBuf> = names.iter().map(|n| dir.join(n)).collect();
    let (images, bits) = load_stack(&paths, read)?;
    Ok(empty(Layout::Exercise, lights, images, names, bits))
}

fn load_yale(dir: &Path, read: &ReadOptions, opts: &LoadOptions) -> Result<Dataset> {
    let files = list_files(dir)?;
    let mut entries: Vec<(String, f64, f64)> = Vec::new();
    let mut bad = Vec::new();
    let mut subjects = std::collections::BTreeMap::<String, usize>::new();
    for f in &files {
        let lower = f.to_ascii_lowercase();
        if !lower.ends_with(".pgm") || lower.ends_with("_ambient.pgm") {
            continue;
        }
        match yale_angles(f) {
            Some((a, e)) if a.abs() <= 180.0 && e.abs() <= 90.0 => {
                *subjects.entry(yale_subject(f)).or_default() += 1;
                entries.push((f.clone(), a, e));
            }
            _ => bad.push(f.clone()),
        }
    }
    if entries.is_empty() {
        return Err(Error::dataset(
            dir,
            "no <subject>_P00A<az>E<el>.pgm images (Yale B layout)",
        ));
    }
    if !bad.is_empty() {
        return Err(Error::dataset(
            dir,
            format!(
                "{} PGM image(s) whose names do not parse as <subject>_P00A<az>E<el>.pgm with azimuth in \
                 [-180, 180] and elevation in [-90, 90] degrees (Yale B layout): {}",
                bad.len(),
                shortlist(&bad)
            ),
        ));
    }
    if subjects.len() > 1 {
        let list: Vec<String> = subjects
            .iter()
            .map(|(o, n)| format!("{o} ({n} images)"))
            .collect();
        return Err(Error::dataset(
            dir,
            format!(
                "images of {} subjects in one folder: {}; put each subject in its own folder",
                subjects.len(),
                list.join(", ")
            ),
        ));
    }
    entries.sort_by(|a, b| a.0.cmp(&b.0));
    let dirs: Vec<[f64; 3]> = entries
        .iter()
        .map(|(_, a, e)| {
            let (a, e) = (a.to_radians(), e.to_radians());
            // A positive azimuth lights the image left: x is mirrored.
            [-e.cos() * a.sin(), e.sin(), e.cos() * a.cos()]
        })
        .collect();
    let lights = Lights::new(&dirs).map_err(|e| Error::dataset(dir, e.to_string()))?;
    let names: Vec<String> = entries.into_iter().map(|e| e.0).collect();
    let paths: Vec<PathBuf> = names.iter().map(|n| dir.join(n)).collect();
    let (mut images, bits) = load_stack(&paths, read)?;
    if opts.subtract_ambient
        && let Some(amb) = files
            .iter()
            .find(|f| f.to_ascii_lowercase().ends_with("_ambient.pgm"))
    {
        let path = dir.join(amb);
        let a = read_image(&path, read)?.data;
        let (_, h, w, c) = images.dim();
        if a.dim() != (h, w, c) {
            return Err(Error::shape(
                format!("ambient image {}", path.display()),
                format!("the images' size {w}x{h}"),
                format!("{}x{}", a.dim().1, a.dim().0),
            ));
        }
        images.outer_iter_mut().into_par_iter().for_each(|mut img| {
            img.zip_mut_with(&a, |v, &amb| *v = (*v - amb).max(0.0));
        });
    }
    Ok(empty(Layout::Yale, lights, images, names, bits))
}

/// Decodes `paths` in parallel into one `(n, h, w, c)` stack.
///
/// Images whose channels are all equal (grey stored as RGB) are kept with
/// one channel if every image of the stack is grey.
///
/// # Errors
/// The first unreadable file (in order); [`Error::Shape`] naming the first
/// image whose size or channel count differs from the first image's.
pub fn load_stack(paths: &[PathBuf], read: &ReadOptions) -> Result<(Array4<f32>, u8)> {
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
    // The headers first: the stack and the decoded images (each held until
    // it is copied in) must fit in the memory limit before any is decoded.
    let infos: Vec<crate::io::image::ImageInfo> = paths
        .par_iter()
        .map(|p| crate::io::image::read_image_info(p))
        .collect::<Result<_>>()?;
    let stack_bytes: u128 = infos
        .iter()
        .map(|i| crate::limits::bytes_of(&[i.width, i.height, 3], 4))
        .sum();
    let decoded_bytes: u128 = infos
        .iter()
        .map(|i| i.decoded_bytes() + i.native_bytes as u128)
        .sum();
    crate::limits::check_memory(
        &format!("the stack of {} images", paths.len()),
        stack_bytes + decoded_bytes,
    )?;
    let decoded: Vec<Result<(DecodedImage, bool)>> = paths
        .par_iter()
        .map(|p| {
            let mut img = read_image(p, read)?;
            if crate::io::image::is_grey(img.data.view()) {
                img.data = img.data.slice(s![.., .., 0..1]).to_owned();
            }
            let one = img.data.dim().2 == 1;
            Ok((img, one))
        })
        .collect();
    let mut imgs = Vec::with_capacity(paths.len());
    for r in decoded {
        imgs.push(r?);
    }
    let all_grey = imgs.iter().all(|(_, g)| *g);
    let (h, w, _) = imgs[0].0.data.dim();
    let c = if all_grey { 1 } else { 3 };
    for (i, (img, _)) in imgs.iter().enumerate() {
        let (hi, wi, _) = img.data.dim();
        if (hi, wi) != (h, w) {
            return Err(Error::shape(
                format!("image {}", paths[i].display()),
                format!("the size of {} ({w}x{h})", paths[0].display()),
                format!("{wi}x{hi}"),
            ));
        }
    }
    let bits = imgs.iter().map(|(i, _)| i.bits).max().unwrap_or(8);
    let mut stack: Array4<f32> = crate::limits::try_zeros("images", (imgs.len(), h, w, c))?;
    stack
        .outer_iter_mut()
        .into_par_iter()
        .zip(imgs.par_iter())
        .for_each(|(mut dst, (img, _))| {
            if img.data.dim().2 == c {
                dst.assign(&img.data);
            } else {
                // A grey image in a colour stack: replicate.
                for ch in 0..c {
                    dst.slice_mut(s![.., .., ch])
                        .assign(&img.data.slice(s![.., .., 0]));
                }
            }
        });
    Ok((stack, bits))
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
