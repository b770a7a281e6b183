//! The UvA exercise layout: `<Name>_<X>_<Y>.png`, the light
//! `normalise([X, Y, z])` in the file name.

use super::{
    Dataset, Layout, LoadOptions, check_names, empty, is_image, is_side_file, list_files,
    read_images,
};
use crate::error::{Error, Result};
use crate::io::image::ReadOptions;
use crate::photometric::Lights;
use std::path::{Path, PathBuf};

/// Exercise file names: `<Name>_<X>_<Y>.<ext>` -> `(X, Y)`, finite numbers.
pub fn exercise_light(name: &str) -> Option<(f64, f64)> {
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
pub fn exercise_object(name: &str) -> String {
    let stem = Path::new(name)
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    stem.rsplitn(3, '_').nth(2).unwrap_or("").to_string()
}

/// Loads an exercise-layout folder.
pub(super) fn load(dir: &Path, read: &ReadOptions, opts: &LoadOptions) -> Result<Dataset> {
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
    check_names(
        dir,
        &bad,
        "<Name>_<X>_<Y> with numbers X and Y (exercise layout)",
        &objects,
        "object",
    )?;
    entries.sort_by(|a, b| a.0.cmp(&b.0));
    let dirs: Vec<[f64; 3]> = entries
        .iter()
        .map(|(_, x, y)| [*x, *y, opts.light_z])
        .collect();
    let lights = Lights::new(&dirs).map_err(|e| Error::dataset(dir, e.to_string()))?;
    let names: Vec<String> = entries.into_iter().map(|e| e.0).collect();
    let paths: Vec<PathBuf> = names.iter().map(|n| dir.join(n)).collect();
    let (images, bits, mask) = read_images(dir, &paths, read, opts)?;
    let mut ds = empty(Layout::Exercise, lights, images, names, bits);
    ds.mask = mask;
    Ok(ds)
}
