//! Looking at the results: `overview.png` per dataset (labelled panels of
//! albedo, normal map, its components, integrability, shaded depth and the
//! error map) and `OUT/index.html`, a static gallery of a `ps` run.

use anyhow::Result;
use ndarray::{Array3, ArrayView2, ArrayView3};
use std::fmt::Write as _;
use std::path::Path;

/// Longest side of an overview panel, pixels.
const PANEL: usize = 256;
/// Label text size and the band above each panel.
const LABEL_PX: f32 = 14.0;
const LABEL_BAND: usize = 22;
const GAP: usize = 8;

/// One labelled picture of the overview: RGB in `[0, 1]`, NaN = no data.
pub struct Panel {
    /// The label above it.
    pub label: String,
    /// `(h, w, 3)`.
    pub rgb: Array3<f32>,
}

impl Panel {
    /// A grey panel from values in `[0, 1]`.
    pub fn grey(label: &str, v: ArrayView2<'_, f32>) -> Panel {
        let (h, w) = v.dim();
        Panel {
            label: label.into(),
            rgb: Array3::from_shape_fn((h, w, 3), |(r, c, _)| v[[r, c]]),
        }
    }

    /// A panel through viridis of `v / max`.
    pub fn viridis(label: &str, v: ArrayView2<'_, f32>, max: f32) -> Panel {
        let (h, w) = v.dim();
        Panel {
            label: label.into(),
            rgb: Array3::from_shape_fn((h, w, 3), |(r, c, ch)| {
                let x = v[[r, c]];
                if x.is_finite() {
                    photoform::io::colourmap(x / max)[ch] as f32 / 255.0
                } else {
                    f32::NAN
                }
            }),
        }
    }

    /// An RGB panel (a grey one repeated) from `(h, w, c)` values in `[0, 1]`.
    pub fn rgb(label: &str, v: ArrayView3<'_, f32>) -> Panel {
        let (h, w, c) = v.dim();
        Panel {
            label: label.into(),
            rgb: Array3::from_shape_fn((h, w, 3), |(r, col, ch)| v[[r, col, ch.min(c - 1)]]),
        }
    }
}

/// The normal map's panels: the encoded map `(n + 1) / 2` and its x, y, z
/// components in grey (`(n + 1) / 2`, as in the exercise's figures).
pub fn normal_panels(normals: ArrayView3<'_, f32>, directx: bool) -> Vec<Panel> {
    let (h, w, _) = normals.dim();
    let sign = |ch: usize| if directx && ch == 1 { -1.0 } else { 1.0 };
    let enc = Array3::from_shape_fn((h, w, 3), |(r, c, ch)| {
        (sign(ch) * normals[[r, c, ch]] + 1.0) / 2.0
    });
    let mut out = vec![Panel {
        label: "normals (n + 1) / 2".into(),
        rgb: enc.clone(),
    }];
    for (ch, name) in ["nx (right)", "ny (up)", "nz (camera)"].iter().enumerate() {
        let label = if directx && ch == 1 {
            "ny (down)"
        } else {
            name
        };
        out.push(Panel::grey(label, enc.index_axis(ndarray::Axis(2), ch)));
    }
    out
}

/// Box-filter `p` down so its longer side is at most [`PANEL`] (NaN-aware).
fn fit(p: &Array3<f32>) -> Array3<f32> {
    let (h, w, _) = p.dim();
    let f = (h.max(w) as f64 / PANEL as f64).ceil().max(1.0) as usize;
    if f == 1 {
        return p.clone();
    }
    let (nh, nw) = (h.div_ceil(f), w.div_ceil(f));
    Array3::from_shape_fn((nh, nw, 3), |(r, c, ch)| {
        let (mut s, mut n) = (0.0f32, 0usize);
        for rr in r * f..((r + 1) * f).min(h) {
            for cc in c * f..((c + 1) * f).min(w) {
                let v = p[[rr, cc, ch]];
                if v.is_finite() {
                    s += v;
                    n += 1;
                }
            }
        }
        if n * 2 >= f * f {
            s / n as f32
        } else {
            f32::NAN
        }
    })
}

/// Writes the panels in rows of `columns` onto a white sheet with a title.
///
/// # Errors
/// A write failure, naming the file.
pub fn write_overview(path: &Path, title: &str, panels: &[Panel], columns: usize) -> Result<()> {
    let fitted: Vec<Array3<f32>> = panels.iter().map(|p| fit(&p.rgb)).collect();
    let label_w = panels
        .iter()
        .map(|p| crate::font::text_width(&p.label, LABEL_PX) + 4)
        .max()
        .unwrap_or(0);
    let cell_w = fitted
        .iter()
        .map(|p| p.dim().1)
        .max()
        .unwrap_or(1)
        .max(120)
        .max(label_w);
    let cell_h = fitted.iter().map(|p| p.dim().0).max().unwrap_or(1);
    let cols = columns.clamp(1, panels.len().max(1));
    let rows = panels.len().div_ceil(cols);
    let title_band = 30;
    let w = GAP + cols * (cell_w + GAP);
    let h = title_band + rows * (LABEL_BAND + cell_h + GAP) + GAP;
    let mut buf = vec![255u8; w * h * 3];
    crate::font::draw(&mut buf, w, GAP, 6, title, 18.0, [0, 0, 0]);
    for (i, (p, img)) in panels.iter().zip(&fitted).enumerate() {
        let (row, col) = (i / cols, i % cols);
        let x0 = GAP + col * (cell_w + GAP);
        let y0 = title_band + row * (LABEL_BAND + cell_h + GAP);
        crate::font::draw(&mut buf, w, x0, y0 + 3, &p.label, LABEL_PX, [40, 40, 40]);
        let (ph, pw, _) = img.dim();
        for r in 0..ph {
            for c in 0..pw {
                let o = ((y0 + LABEL_BAND + r) * w + x0 + c) * 3;
                for ch in 0..3 {
                    let v = img[[r, c, ch]];
                    // No data: black, as in the other pictures.
                    buf[o + ch] = if v.is_finite() {
                        (v.clamp(0.0, 1.0) * 255.0).round() as u8
                    } else {
                        0
                    };
                }
            }
        }
    }
    photoform::io::write_rgb8(path, w, h, &buf)?;
    Ok(())
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// Percent-encodes a relative path for an attribute (keeps `/`).
fn url(s: &str) -> String {
    let mut out = String::new();
    for b in s.bytes() {
        match b {
            b'A'..=b'Z' | b'a'..=b'z' | b'0'..=b'9' | b'-' | b'_' | b'.' | b'/' | b'~' => {
                out.push(b as char)
            }
            _ => {
                let _ = write!(out, "%{b:02X}");
            }
        }
    }
    out
}

/// The pictures shown large in the gallery, in order, when present.
const SHOWN: [&str; 6] = [
    "overview.png",
    "normals.png",
    "albedo.png",
    "depth.png",
    "error.png",
    "integrability.png",
];

/// `index.html` for the result folders `names` inside `out` (each with
/// its `summary.json`): static HTML, no scripts, every picture and file
/// linked relative to `out`.
pub fn index_html(out: &Path, names: &[String]) -> Result<String> {
    let mut html = String::from(
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n\
         <title>photoform ps results</title>\n<style>\n\
         body { font-family: sans-serif; margin: 1.5em; background: #fafafa; color: #222; }\n\
         section { margin-bottom: 2.5em; }\n\
         img { max-width: 100%; border: 1px solid #ccc; background: #fff; }\n\
         .thumbs img { height: 180px; width: auto; margin: 0 0.5em 0.5em 0; }\n\
         table { border-collapse: collapse; }\n\
         td, th { padding: 0.15em 0.8em 0.15em 0; text-align: left; }\n\
         </style>\n</head>\n<body>\n<h1>photoform ps results</h1>\n<ul>\n",
    );
    for n in names {
        let _ = writeln!(html, "<li><a href=\"#{}\">{}</a></li>", url(n), escape(n));
    }
    html += "</ul>\n";
    for n in names {
        let dir = out.join(n);
        let path = dir.join("summary.json");
        let _ = writeln!(html, "<section id=\"{}\">\n<h2>{}</h2>", url(n), escape(n));
        // A summary that does not read (altered, or not ours) is shown as
        // such: it never stops the gallery or the run that refreshes it.
        let s: serde_json::Value = match std::fs::read_to_string(&path)
            .map_err(|e| photoform::error::io_text(&e))
            .and_then(|t| serde_json::from_str(&t).map_err(|e| e.to_string()))
        {
            Ok(v) => v,
            Err(e) => {
                let _ = writeln!(
                    html,
                    "<p>{}/summary.json does not read: {}</p>\n</section>",
                    escape(n),
                    escape(&e)
                );
                continue;
            }
        };
        html += "<table>\n";
        let row = |k: &str, v: String| format!("<tr><th>{}</th><td>{}</td></tr>\n", k, escape(&v));
        html += &row(
            "images",
            format!("{} of {}x{}", s["images"], s["width"], s["height"]),
        );
        html += &row("method", s["method"].as_str().unwrap_or("").to_string());
        html += &row(
            "integration",
            s["integration"].as_str().unwrap_or("").to_string(),
        );
        html += &row("mask", s["mask"].as_str().unwrap_or("").to_string());
        html += &row("pixels solved", s["pixels_solved"].to_string());
        if let Some(e) = s["angular_error_deg"].as_object() {
            html += &row(
                "angular error",
                format!(
                    "mean {:.2}°, median {:.2}°",
                    e["mean"].as_f64().unwrap_or(f64::NAN),
                    e["median"].as_f64().unwrap_or(f64::NAN)
                ),
            );
        }
        html += "</table>\n";
        let outputs: Vec<String> = s["outputs"]
            .as_array()
            .map(|a| {
                a.iter()
                    .filter_map(|v| v.as_str().map(String::from))
                    .collect()
            })
            .unwrap_or_default();
        html += "<p class=\"thumbs\">\n";
        for f in SHOWN {
            if outputs.iter().any(|o| o == f) && dir.join(f).is_file() {
                let rel = url(&format!("{n}/{f}"));
                let _ = writeln!(
                    html,
                    "<a href=\"{rel}\"><img src=\"{rel}\" alt=\"{} {}\"></a>",
                    escape(n),
                    escape(f)
                );
            }
        }
        html += "</p>\n<p>files: ";
        let links: Vec<String> = outputs
            .iter()
            .filter(|f| dir.join(f).is_file())
            .map(|f| format!("<a href=\"{}\">{}</a>", url(&format!("{n}/{f}")), escape(f)))
            .collect();
        html += &links.join(", ");
        html += "</p>\n</section>\n";
    }
    html += "</body>\n</html>\n";
    Ok(html)
}
