//! The DiLiGenT layout: `filenames.txt`, `light_directions.txt` (rows
//! `x y z`), optional `light_intensities.txt` (rows `r g b`), `mask.png`,
//! `Normal_gt.mat`.

use super::{
    Dataset, Layout, LoadOptions, check_direction, data_lines, empty, lights_with_context, number,
    read_images, read_text,
};
use crate::error::{Error, Result};
use crate::io::image::ReadOptions;
use crate::io::mat::read_mat_variable;
use ndarray::{Array3, Axis};
use std::path::{Path, PathBuf};

/// The names of `filenames.txt`, one per non-blank line.
pub fn parse_filenames(text: &str) -> Vec<String> {
    numbered_names(text).map(|(_, n)| n.to_string()).collect()
}

/// The names of `filenames.txt` with their line numbers (from 1).
fn numbered_names(text: &str) -> impl Iterator<Item = (usize, &str)> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    text.lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty())
}

/// A file listed twice would be used twice (its light counted twice).
fn refuse_repeats(text: &str, file: &Path) -> Result<()> {
    let mut seen = std::collections::HashMap::new();
    for (line, name) in numbered_names(text) {
        if let Some(first) = seen.insert(name, line) {
            return Err(Error::dataset(
                file,
                format!("line {line}: {name} is listed twice (first on line {first})"),
            ));
        }
    }
    Ok(())
}

/// Rows of three numbers (`light_directions.txt`, `light_intensities.txt`):
/// `(line, [a, b, c])`; `#` comments and blank lines skipped.
///
/// # Errors
/// [`Error::Dataset`] naming `file` and the line: not three fields, or not numbers.
pub fn parse_rows_of_three(text: &str, file: &Path) -> Result<Vec<(usize, [f64; 3])>> {
    let mut out = Vec::new();
    for (line, f) in data_lines(text) {
        if f.len() != 3 {
            return Err(Error::dataset(
                file,
                format!("line {line}: expected 3 numbers, got {}", f.len()),
            ));
        }
        out.push((
            line,
            [
                number(f[0], file, line)?,
                number(f[1], file, line)?,
                number(f[2], file, line)?,
            ],
        ));
    }
    Ok(out)
}

/// One row of `file` per image of `filenames.txt`.
fn same_count(rows: usize, images: usize, what: &str, file: &Path) -> Result<()> {
    if rows != images {
        return Err(Error::dataset(
            file,
            format!("{rows} {what} but filenames.txt lists {images} images"),
        ));
    }
    Ok(())
}

/// Loads a DiLiGenT-layout folder.
pub(super) fn load(dir: &Path, read: &ReadOptions, opts: &LoadOptions) -> Result<Dataset> {
    let names_file = dir.join("filenames.txt");
    let text = read_text(&names_file)?;
    let names = parse_filenames(&text);
    refuse_repeats(&text, &names_file)?;
    let dir_file = dir.join("light_directions.txt");
    let rows = parse_rows_of_three(&read_text(&dir_file)?, &dir_file)?;
    let dirs: Vec<[f64; 3]> = rows.iter().map(|r| r.1).collect();
    same_count(dirs.len(), names.len(), "light directions", &dir_file)?;
    for (line, d) in &rows {
        check_direction(*d, &dir_file, *line)?;
    }
    let mut lights = lights_with_context(&dirs, &dir_file)?;
    let int_file = dir.join("light_intensities.txt");
    if int_file.is_file() {
        let e: Vec<[f64; 3]> = parse_rows_of_three(&read_text(&int_file)?, &int_file)?
            .into_iter()
            .map(|r| r.1)
            .collect();
        same_count(e.len(), names.len(), "intensities", &int_file)?;
        let rows: Vec<Vec<f64>> = e.iter().map(|r| r.to_vec()).collect();
        lights = lights
            .with_intensities(&rows)
            .map_err(|e| Error::dataset(&int_file, e.to_string()))?;
    }
    let paths: Vec<PathBuf> = names.iter().map(|n| dir.join(n)).collect();
    let (images, bits, mask) = read_images(dir, &paths, read, opts)?;
    let mut ds = empty(Layout::Diligent, lights, images, names, bits);
    ds.mask = mask;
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
        // MATLAB's column-major h x w x 3: axes reversed, a (3, w, h) array.
        let col = ndarray::ArrayView3::from_shape((3, w, h), &m.data[..])
            .map_err(|e| Error::format(&gt, format!("Normal_gt: {e}")))?
            .reversed_axes();
        let mut n = Array3::<f32>::zeros((h, w, 3));
        n.zip_mut_with(&col, |d, &s| *d = s as f32);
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
