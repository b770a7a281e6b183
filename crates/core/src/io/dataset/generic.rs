//! The generic layout: images plus `lights.txt`, one line per image:
//! `<file> <x> <y> <z> [intensity | r g b]` (`#` comments, blank lines
//! allowed); `mask.png` and `normals_gt.{exr,png}` optional.

use super::{
    Dataset, Layout, LoadOptions, check_direction, data_lines, empty, image_number, is_image,
    is_side_file, lights_with_context, list_files, number, read_images, read_text, shortlist,
};
use crate::error::{Error, Result};
use crate::io::image::{ReadOptions, read_normal_map_lenient};
use crate::photometric::Lights;
use std::path::{Path, PathBuf};

/// The content of a `lights.txt`: the image names in order, their lights.
#[derive(Debug, Clone)]
pub struct GenericLights {
    /// Image file names, relative to the folder.
    pub names: Vec<String>,
    /// Directions (normalised) and intensities, if given.
    pub lights: Lights,
}

/// Parses the text of a `lights.txt` (`file` names it in errors).
///
/// # Errors
/// [`Error::Dataset`] naming the file and line: a wrong field count, a value
/// that is not a number, a zero or non-finite direction, an intensity that
/// is not finite and positive, intensities on some lines only, a name
/// listed twice, no lines, or unusable lights (fewer than 3, coplanar).
pub fn parse_lights_txt(text: &str, file: &Path) -> Result<GenericLights> {
    let (mut names, mut dirs, mut intens) = (Vec::new(), Vec::new(), Vec::new());
    let mut seen = std::collections::HashMap::<String, usize>::new();
    for (line, f) in data_lines(text) {
        if !matches!(f.len(), 4 | 5 | 7) {
            return Err(Error::dataset(
                file,
                format!(
                    "line {line}: expected `<file> <x> <y> <z>` optionally followed by 1 or 3 intensities, got {} fields",
                    f.len()
                ),
            ));
        }
        let d = [
            number(f[1], file, line)?,
            number(f[2], file, line)?,
            number(f[3], file, line)?,
        ];
        check_direction(d, file, line)?;
        let e: Vec<f64> = f[4..]
            .iter()
            .map(|t| number(t, file, line))
            .collect::<Result<_>>()?;
        if e.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
            return Err(Error::dataset(
                file,
                format!("line {line}: intensity {e:?} must be finite and > 0"),
            ));
        }
        if let Some(first) = seen.insert(f[0].to_string(), line) {
            return Err(Error::dataset(
                file,
                format!(
                    "line {line}: {} is listed twice (first on line {first})",
                    f[0]
                ),
            ));
        }
        names.push(f[0].to_string());
        dirs.push(d);
        intens.push(e);
    }
    if names.is_empty() {
        return Err(Error::dataset(file, "no lights listed"));
    }
    let mut lights = lights_with_context(&dirs, file)?;
    let with_e = intens.iter().filter(|e| !e.is_empty()).count();
    if with_e > 0 {
        if with_e != intens.len() {
            return Err(Error::dataset(
                file,
                "some lines give intensities and some do not",
            ));
        }
        lights = lights
            .with_intensities(&intens)
            .map_err(|e| Error::dataset(file, e.to_string()))?;
    }
    Ok(GenericLights { names, lights })
}

/// Loads a generic-layout folder: its `lights.txt`, or the lights file of
/// [`LoadOptions::lights`] with its names matched to the folder's images.
pub(super) fn load(dir: &Path, read: &ReadOptions, opts: &LoadOptions) -> Result<Dataset> {
    let file = opts
        .lights
        .clone()
        .unwrap_or_else(|| dir.join("lights.txt"));
    let GenericLights { names, lights } = parse_lights_txt(&read_text(&file)?, &file)?;
    let images: Vec<String> = list_files(dir)?
        .into_iter()
        .filter(|f| is_image(Path::new(f)) && !is_side_file(f))
        .collect();
    let names = if opts.lights.is_some() {
        match_names(&names, &images, &file, dir)?
    } else {
        names
    };
    // Every image in the folder must be listed (the mask and ground truth aside).
    let listed: std::collections::HashSet<&str> = names.iter().map(String::as_str).collect();
    let unlisted: Vec<String> = images
        .into_iter()
        .filter(|f| !listed.contains(f.as_str()))
        .collect();
    if !unlisted.is_empty() {
        return Err(Error::dataset(
            &file,
            format!(
                "lists {} images but {} holds {} more: {}",
                names.len(),
                dir.display(),
                unlisted.len(),
                shortlist(&unlisted)
            ),
        ));
    }
    let paths: Vec<PathBuf> = names.iter().map(|n| dir.join(n)).collect();
    let (images, bits, mask) = read_images(dir, &paths, read, opts)?;
    let mut ds = empty(Layout::Generic, lights, images, names, bits);
    ds.mask = mask;
    for gt in ["normals_gt.exr", "normals_gt.png"] {
        if dir.join(gt).is_file() {
            ds.normals_gt = Some(read_normal_map_lenient(&dir.join(gt), opts.directx)?);
            break;
        }
    }
    Ok(ds)
}

/// The folder's image for each name of an outside lights file: the image of
/// that name, or else the one whose name carries the same number
/// ([`image_number`]).
fn match_names(
    names: &[String],
    images: &[String],
    file: &Path,
    dir: &Path,
) -> Result<Vec<String>> {
    let present: std::collections::HashSet<&str> = images.iter().map(String::as_str).collect();
    let mut by_number = std::collections::HashMap::<u64, Vec<&str>>::new();
    for f in images {
        if let Some(k) = image_number(f) {
            by_number.entry(k).or_default().push(f);
        }
    }
    names
        .iter()
        .map(|n| {
            if present.contains(n.as_str()) {
                return Ok(n.clone());
            }
            let Some(k) = image_number(n) else {
                return Err(Error::dataset(
                    file,
                    format!("{n}: no image of that name in {}", dir.display()),
                ));
            };
            match by_number.get(&k).map(Vec::as_slice) {
                Some([one]) => Ok(one.to_string()),
                Some(many) => Err(Error::dataset(
                    file,
                    format!(
                        "{n}: several images of {} carry the number {k}: {}",
                        dir.display(),
                        many.join(", ")
                    ),
                )),
                None => Err(Error::dataset(
                    file,
                    format!(
                        "{n}: no image of that name or with the number {k} in {}",
                        dir.display()
                    ),
                )),
            }
        })
        .collect()
}
