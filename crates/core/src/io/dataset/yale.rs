//! Yale Face Database B: `<subject>_P00A<±aaa>E<±ee>.pgm`, azimuth and
//! elevation in the file name, `<subject>_P00_Ambient.pgm` subtracted.

use super::{Dataset, Layout, LoadOptions, check_names, empty, list_files, load_stack};
use crate::error::{Error, Result};
use crate::io::image::{ReadOptions, read_image};
use crate::photometric::Lights;
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// The subject of a Yale B file name: `yaleB02` of `yaleB02_P00A+000E+00.pgm`.
pub fn yale_subject(name: &str) -> String {
    name.find("_P00").map_or(name, |i| &name[..i]).to_string()
}

/// Yale B file names: `<subject>_P00A<±aaa>E<±ee>.pgm` -> (azimuth, elevation) in degrees.
pub fn yale_angles(name: &str) -> Option<(f64, f64)> {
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

/// Loads a Yale B folder.
pub(super) fn load(dir: &Path, read: &ReadOptions, opts: &LoadOptions) -> Result<Dataset> {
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
    check_names(
        dir,
        &bad,
        "<subject>_P00A<az>E<el>.pgm with azimuth in [-180, 180] and elevation in [-90, 90] \
         degrees (Yale B layout)",
        &subjects,
        "subject",
    )?;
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
    let mask = match paths.first() {
        Some(first) => super::dataset_mask(dir, first, opts)?,
        None => None,
    };
    let mut stack = crate::photometric::Stack::from_f32(images)?;
    if opts.pack
        && let Some(m) = &mask
    {
        stack = stack.pack(m)?;
    }
    let mut ds = empty(Layout::Yale, lights, stack, names, bits);
    ds.mask = mask;
    Ok(ds)
}
