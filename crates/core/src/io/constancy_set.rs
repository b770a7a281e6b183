//! Colour-constancy datasets on disk: images with ground-truth illuminants.
//!
//! | layout | recognised by | content |
//! |---|---|---|
//! | `cc2018` | `data/` and `labels/` folders | `data/<name>.npy` float (h, w, 3) linear RGB, `labels/<name>.npy` (3,) illuminant |
//! | `generic` | one `.csv` file (`illuminants.csv` preferred) | rows `file,r,g,b` (a header line is allowed); the images beside it |

use crate::error::{Error, Result};
use crate::io::dataset::natural_cmp;
use crate::io::{ReadOptions, read_image, read_npy, read_npy_image};
use ndarray::{Array3, Ix3};
use std::path::{Path, PathBuf};

/// One image and its true illuminant.
#[derive(Debug, Clone, PartialEq)]
pub struct Item {
    /// Display name.
    pub name: String,
    /// Image file.
    pub path: PathBuf,
    /// Ground-truth illuminant (any scale).
    pub truth: [f64; 3],
}

/// A dataset: its layout and items (`cc2018`: in the natural order of the
/// file names, so `2_x.npy` comes before `10_x.npy` and consecutive shots
/// stay consecutive; `generic`: in the CSV's order).
#[derive(Debug, Clone, PartialEq)]
pub struct ConstancySet {
    /// The folder.
    pub path: PathBuf,
    /// `cc2018` or `generic`.
    pub layout: &'static str,
    /// The images.
    pub items: Vec<Item>,
}

fn three(path: &Path, v: &[f64]) -> Result<[f64; 3]> {
    match v {
        [r, g, b] if [r, g, b].iter().all(|x| x.is_finite() && **x >= 0.0) => Ok([*r, *g, *b]),
        _ => Err(Error::format(
            path,
            format!("expected three finite numbers >= 0 (r, g, b), got {v:?}"),
        )),
    }
}

/// Loads the item list of a dataset folder (images are read on demand).
///
/// # Errors
/// [`Error::Io`] for a missing folder, [`Error::Dataset`] naming the file
/// (and line) for anything inconsistent.
pub fn load_constancy_set(dir: &Path) -> Result<ConstancySet> {
    if !dir.is_dir() {
        return Err(Error::io(
            dir,
            std::io::Error::new(std::io::ErrorKind::NotFound, "no such folder"),
        ));
    }
    let list = |d: &Path| -> Result<Vec<PathBuf>> {
        let mut v: Vec<PathBuf> = std::fs::read_dir(d)
            .map_err(|e| Error::io(d, e))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file())
            .collect();
        // Natural order (index order for `<idx>_<name>.npy`): `blocks`
        // folds rely on consecutive shots being consecutive here.
        v.sort_by(|a, b| {
            let name = |p: &PathBuf| p.file_name().map(|n| n.to_string_lossy().into_owned());
            match (name(a), name(b)) {
                (Some(x), Some(y)) => natural_cmp(&x, &y).then_with(|| a.cmp(b)),
                _ => a.cmp(b),
            }
        });
        Ok(v)
    };
    if dir.join("data").is_dir() && dir.join("labels").is_dir() {
        let mut items = Vec::new();
        for p in list(&dir.join("data"))? {
            if p.extension().and_then(|e| e.to_str()) != Some("npy") {
                continue;
            }
            let name = p
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            let label = dir.join("labels").join(&name);
            if !label.is_file() {
                return Err(Error::dataset(&label, format!("no label for data/{name}")));
            }
            let v = read_npy(&label)?;
            let truth = three(&label, v.as_slice().unwrap_or(&[]))?;
            if truth.iter().all(|&x| x == 0.0) {
                return Err(Error::dataset(&label, "the illuminant is zero"));
            }
            items.push(Item {
                name: name.trim_end_matches(".npy").to_string(),
                path: p,
                truth,
            });
        }
        if items.is_empty() {
            return Err(Error::dataset(dir.join("data"), "no .npy images"));
        }
        return Ok(ConstancySet {
            path: dir.to_path_buf(),
            layout: "cc2018",
            items,
        });
    }
    let files = list(dir)?;
    let csvs: Vec<&PathBuf> = files
        .iter()
        .filter(|p| p.extension().and_then(|e| e.to_str()) == Some("csv"))
        .collect();
    let csv = match csvs
        .iter()
        .find(|p| p.file_name().is_some_and(|n| n == "illuminants.csv"))
    {
        Some(p) => (*p).clone(),
        None if csvs.len() == 1 => csvs[0].clone(),
        None if csvs.is_empty() => {
            return Err(Error::dataset(
                dir,
                "no constancy dataset: expected data/ and labels/ folders (cc2018) or a CSV of `file,r,g,b` (generic)",
            ));
        }
        None => {
            return Err(Error::dataset(
                dir,
                "several .csv files; name the ground truth illuminants.csv",
            ));
        }
    };
    let text = crate::io::read_text(&csv)?;
    let items = parse_illuminants_csv(&text, dir, &csv)?;
    Ok(ConstancySet {
        path: dir.to_path_buf(),
        layout: "generic",
        items,
    })
}

/// Parses the text of a generic layout's CSV (rows `file,r,g,b`, `,` `;`
/// or tab separated, `#` comments, one header line allowed); the images
/// are in `dir`, `csv` names the file in errors.
///
/// # Errors
/// [`Error::Dataset`] naming the file and line: a wrong field count,
/// values that are not three finite numbers, a zero illuminant, no rows.
pub fn parse_illuminants_csv(text: &str, dir: &Path, csv: &Path) -> Result<Vec<Item>> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut items = Vec::new();
    let mut first_line = std::collections::HashMap::<String, usize>::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split([',', ';', '\t']).map(str::trim).collect();
        if f.len() != 4 {
            return Err(Error::dataset(
                csv,
                format!(
                    "line {}: expected `file,r,g,b`, got {} fields",
                    i + 1,
                    f.len()
                ),
            ));
        }
        let nums: std::result::Result<Vec<f64>, _> =
            f[1..].iter().map(|v| v.parse::<f64>()).collect();
        let Ok(nums) = nums else {
            if items.is_empty() {
                continue; // a header line
            }
            return Err(Error::dataset(
                csv,
                format!("line {}: {:?} are not three numbers", i + 1, &f[1..]),
            ));
        };
        let truth =
            three(csv, &nums).map_err(|e| Error::dataset(csv, format!("line {}: {e}", i + 1)))?;
        if truth.iter().all(|&v| v == 0.0) {
            return Err(Error::dataset(
                csv,
                format!("line {}: the illuminant is zero", i + 1),
            ));
        }
        if let Some(j) = first_line.insert(f[0].to_string(), i + 1) {
            return Err(Error::dataset(
                csv,
                format!(
                    "line {}: {} is listed twice (first on line {j}): each image once",
                    i + 1,
                    f[0]
                ),
            ));
        }
        items.push(Item {
            name: f[0].to_string(),
            path: dir.join(f[0]),
            truth,
        });
    }
    if items.is_empty() {
        return Err(Error::dataset(csv, "no rows"));
    }
    Ok(items)
}

/// Reads an item's image as linear `(h, w, 3)` f32.
///
/// # Errors
/// As [`read_rgb`].
pub fn read_item(item: &Item, srgb: bool) -> Result<Array3<f32>> {
    read_rgb(&item.path, srgb)
}

/// Reads an RGB image file or an `(h, w, 3)` `.npy` array as linear f32
/// (an integer array scaled as the Python module scales it: uint8 by 1/255,
/// uint16 by 1/65535; with `srgb`, its values decoded from sRGB as an
/// image file's are).
///
/// # Errors
/// As [`read_image`] / [`read_npy`]; [`Error::Format`] if not RGB.
pub fn read_rgb(path: &Path, srgb: bool) -> Result<Array3<f32>> {
    let img = if path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("npy"))
    {
        let mut a = read_npy_image(path)?
            .into_dimensionality::<Ix3>()
            .map_err(|_| Error::format(path, "expected an (h, w, 3) array"))?;
        if srgb {
            a.mapv_inplace(crate::io::srgb_to_linear);
        }
        a
    } else {
        read_image(path, &ReadOptions { srgb })?.data
    };
    if img.dim().2 != 3 {
        return Err(Error::format(
            path,
            format!("expected 3 channels, got {}", img.dim().2),
        ));
    }
    Ok(img)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A float64 `.npy` of `vals` with the given shape.
    fn npy(shape: &str, vals: &[f64]) -> Vec<u8> {
        let data: Vec<u8> = vals.iter().flat_map(|v| v.to_le_bytes()).collect();
        crate::io::npy::npy("<f8", shape, false, &data)
    }

    #[test]
    fn cc2018_items_are_in_index_order() -> Result<()> {
        let dir = tempfile::tempdir().map_err(|e| Error::io(Path::new("tempdir"), e))?;
        let (data, labels) = (dir.path().join("data"), dir.path().join("labels"));
        for d in [&data, &labels] {
            std::fs::create_dir(d).map_err(|e| Error::io(d, e))?;
        }
        for name in ["10_c", "2_b", "1_a", "19_e", "100_f", "11_d"] {
            let f = format!("{name}.npy");
            let w = |p: PathBuf, b: Vec<u8>| std::fs::write(&p, b).map_err(|e| Error::io(&p, e));
            w(data.join(&f), npy("(1, 1, 3)", &[0.2, 0.3, 0.4]))?;
            w(labels.join(&f), npy("(3,)", &[0.3, 0.4, 0.3]))?;
        }
        let set = load_constancy_set(dir.path())?;
        let names: Vec<&str> = set.items.iter().map(|i| i.name.as_str()).collect();
        assert_eq!(names, ["1_a", "2_b", "10_c", "11_d", "19_e", "100_f"]);
        Ok(())
    }

    #[test]
    fn csv_rows_are_checked() {
        let (dir, csv) = (Path::new("set"), Path::new("set/illuminants.csv"));
        let ok = parse_illuminants_csv("file,r,g,b\na.png,1,1,1\nb.png,0.5,1,0\n", dir, csv);
        assert_eq!(ok.map(|v| v.len()).ok(), Some(2));
        let e = parse_illuminants_csv("a.png,1,1,1\nb.png,1,1,1\na.png,2,1,1\n", dir, csv)
            .map(|_| ())
            .map_err(|e| e.to_string());
        assert!(
            e.as_ref().is_err_and(|m| m.contains("line 3")
                && m.contains("a.png is listed twice (first on line 1)")
                && m.contains("illuminants.csv")),
            "{e:?}"
        );
        let e = parse_illuminants_csv("a.png,1,-0.2,1\n", dir, csv)
            .map(|_| ())
            .map_err(|e| e.to_string());
        assert!(
            e.as_ref()
                .is_err_and(|m| m.contains("line 1") && m.contains(">= 0") && m.contains("-0.2")),
            "{e:?}"
        );
    }
}
