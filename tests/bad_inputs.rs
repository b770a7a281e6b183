//! The bad-input catalogue of the command line: corrupt, truncated,
//! zero-byte and lying-header files, decompression bombs, unreadable paths,
//! non-UTF-8 names, NaN and infinity, huge requests. Every case must end in
//! a clear error (the exit code it names, a message naming the file or
//! option) or a correct result: never a panic, an abort or a hang, and a
//! failed input leaves no output behind. The Python half of the catalogue
//! is `tests/python/test_bad_inputs.py`; interrupts and concurrent runs on
//! one output are in `tests/outputs.rs`.

#![allow(clippy::unwrap_used)]

use assert_cmd::Command;
use std::ffi::OsString;
use std::io::Write;
use std::path::Path;
use std::time::Duration;

/// No case may take longer than this (a hang is a failure).
const TIMEOUT: Duration = Duration::from_secs(60);

/// One entry of the catalogue.
struct Case {
    /// What is wrong.
    name: &'static str,
    /// Builds the inputs in the case's folder; returns the arguments.
    setup: fn(&Path) -> Vec<OsString>,
    /// The exit code.
    code: i32,
    /// Words the stderr line must contain.
    needles: &'static [&'static str],
}

fn args(v: &[&str]) -> Vec<OsString> {
    v.iter().map(OsString::from).collect()
}

// ---- file makers -----------------------------------------------------------

fn png_grey(path: &Path, w: u32, h: u32, v: u8) {
    image::GrayImage::from_pixel(w, h, image::Luma([v]))
        .save(path)
        .unwrap();
}

/// A generic dataset of three 8x6 grey PNGs (`0.png` ...).
fn dataset(dir: &Path) {
    std::fs::create_dir_all(dir).unwrap();
    for k in 0..3u8 {
        png_grey(&dir.join(format!("{k}.png")), 8, 6, 100 + 10 * k);
    }
    std::fs::write(
        dir.join("lights.txt"),
        "0.png 0 0 1\n1.png 0.5 0 1\n2.png 0 0.5 1\n",
    )
    .unwrap();
}

/// `ps DIR/d -o DIR/out -q` after `dataset(DIR/d)` and `edit(DIR/d)`.
fn ps_with(dir: &Path, edit: impl FnOnce(&Path)) -> Vec<OsString> {
    let d = dir.join("d");
    dataset(&d);
    edit(&d);
    vec![
        "ps".into(),
        d.into_os_string(),
        "-o".into(),
        dir.join("out").into_os_string(),
        "-q".into(),
    ]
}

fn crc32(data: &[u8]) -> u32 {
    let mut c = 0xffff_ffffu32;
    for &b in data {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xedb8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

fn chunk(out: &mut Vec<u8>, ty: &[u8; 4], data: &[u8]) {
    out.extend_from_slice(&(data.len() as u32).to_be_bytes());
    let mut body = ty.to_vec();
    body.extend_from_slice(data);
    out.extend_from_slice(&body);
    out.extend_from_slice(&crc32(&body).to_be_bytes());
}

/// A PNG whose header claims `w x h` (RGBA, 16-bit) over a few bytes of data.
fn lying_png(w: u32, h: u32) -> Vec<u8> {
    let mut out = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut ihdr = w.to_be_bytes().to_vec();
    ihdr.extend_from_slice(&h.to_be_bytes());
    ihdr.extend_from_slice(&[16, 6, 0, 0, 0]);
    chunk(&mut out, b"IHDR", &ihdr);
    let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::best());
    z.write_all(&[0u8; 1024]).unwrap();
    chunk(&mut out, b"IDAT", &z.finish().unwrap());
    chunk(&mut out, b"IEND", &[]);
    out
}

/// An 8-bit grey PNG of `w x h` zeros: a real image that inflates from a
/// few kilobytes to `w * h` bytes (a decompression bomb when large).
fn zero_png(w: u32, h: u32) -> Vec<u8> {
    let mut out = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut ihdr = w.to_be_bytes().to_vec();
    ihdr.extend_from_slice(&h.to_be_bytes());
    ihdr.extend_from_slice(&[8, 0, 0, 0, 0]);
    chunk(&mut out, b"IHDR", &ihdr);
    let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::best());
    let row = vec![0u8; w as usize + 1];
    for _ in 0..h {
        z.write_all(&row).unwrap();
    }
    chunk(&mut out, b"IDAT", &z.finish().unwrap());
    chunk(&mut out, b"IEND", &[]);
    out
}

/// A float RGB EXR written by photoform.
fn exr(path: &Path, v: f32) {
    let a = ndarray::Array3::<f32>::from_elem((6, 8, 3), v);
    photoform::io::write_exr(path, a.view(), "Y").unwrap();
}

/// `integrate d/n.exr -o d/out EXTRA...` on a 6x8 normal map of `v`.
fn integrate_exr(d: &Path, v: f32, extra: &[&str]) -> Vec<OsString> {
    let p = d.join("n.exr");
    exr(&p, v);
    let mut a: Vec<OsString> = vec![
        "integrate".into(),
        p.into(),
        "-o".into(),
        d.join("out").into(),
    ];
    a.extend(extra.iter().map(OsString::from));
    a
}

/// Patches the EXR `dataWindow` (box2i) to `w x h`.
fn lie_about_exr_size(path: &Path, w: i32, h: i32) {
    let mut b = std::fs::read(path).unwrap();
    let key = b"dataWindow\0box2i\0";
    let i = b.windows(key.len()).position(|x| x == key).unwrap() + key.len() + 4;
    b[i + 8..i + 12].copy_from_slice(&(w - 1).to_le_bytes());
    b[i + 12..i + 16].copy_from_slice(&(h - 1).to_le_bytes());
    std::fs::write(path, b).unwrap();
}

/// A MAT-file with one compressed element inflating to `mb` MiB of zeros.
fn mat_bomb(path: &Path, mb: usize) {
    let mut h = vec![b' '; 116];
    h[..10].copy_from_slice(b"MATLAB 5.0");
    h.extend_from_slice(&[0; 8]);
    h.extend_from_slice(&[0x00, 0x01]);
    h.extend_from_slice(b"IM");
    let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::best());
    // A matrix element tag claiming the whole inflated size, then zeros.
    let n = (mb << 20) as u32;
    z.write_all(&14u32.to_le_bytes()).unwrap();
    z.write_all(&(n - 8).to_le_bytes()).unwrap();
    let block = vec![0u8; 1 << 20];
    for _ in 0..mb {
        z.write_all(&block).unwrap();
    }
    let data = z.finish().unwrap();
    h.extend_from_slice(&15u32.to_le_bytes());
    h.extend_from_slice(&(data.len() as u32).to_le_bytes());
    h.extend_from_slice(&data);
    std::fs::write(path, h).unwrap();
}

/// `.npy` bytes: a version-1 header for `descr` and `shape`, then `data`.
fn npy_bytes(descr: &str, shape: &str, data: &[u8]) -> Vec<u8> {
    let dict = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
    // Magic (6), version (2), length (2), the dict, spaces, a newline: to 64 bytes.
    let total = (10 + dict.len() + 1).div_ceil(64) * 64;
    let header = format!("{dict:<width$}\n", width = total - 11);
    [
        &b"\x93NUMPY\x01\x00"[..],
        &(header.len() as u16).to_le_bytes(),
        header.as_bytes(),
        data,
    ]
    .concat()
}

/// A `.npy` whose header claims `shape` over `bytes` bytes of data.
fn npy(path: &Path, shape: &str, bytes: usize) {
    std::fs::write(path, npy_bytes("<f4", shape, &vec![0u8; bytes])).unwrap();
}

/// A cc2018-layout constancy set with one 4x4 image.
fn constancy_set(dir: &Path, image: impl FnOnce(&Path), label: &[f64]) {
    std::fs::create_dir_all(dir.join("data")).unwrap();
    std::fs::create_dir_all(dir.join("labels")).unwrap();
    image(&dir.join("data/a.npy"));
    let out = npy_bytes(
        "<f8",
        "(3,)",
        &label
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect::<Vec<u8>>(),
    );
    std::fs::write(dir.join("labels/a.npy"), out).unwrap();
}

fn rgb_png(path: &Path, rgb: [u8; 3]) {
    image::RgbImage::from_pixel(8, 6, image::Rgb(rgb))
        .save(path)
        .unwrap();
}

// ---- the catalogue ---------------------------------------------------------

const CASES: &[Case] = &[
    // Image files in a dataset.
    Case {
        name: "zero-byte image",
        setup: |d| ps_with(d, |d| std::fs::write(d.join("1.png"), b"").unwrap()),
        code: 1,
        needles: &["1.png"],
    },
    Case {
        name: "truncated PNG (header only)",
        setup: |d| {
            ps_with(d, |d| {
                let b = std::fs::read(d.join("1.png")).unwrap();
                std::fs::write(d.join("1.png"), &b[..33]).unwrap();
            })
        },
        code: 1,
        needles: &["1.png", "cannot decode"],
    },
    Case {
        name: "PNG with corrupt compressed data",
        setup: |d| {
            ps_with(d, |d| {
                let mut b = std::fs::read(d.join("2.png")).unwrap();
                let n = b.len();
                for x in &mut b[n - 30..n - 14] {
                    *x ^= 0x5a;
                }
                std::fs::write(d.join("2.png"), b).unwrap();
            })
        },
        code: 1,
        needles: &["2.png"],
    },
    Case {
        name: "PNG header claiming 65535x65535 RGBA16 (51 GiB decoded)",
        setup: |d| {
            ps_with(d, |d| {
                std::fs::write(d.join("0.png"), lying_png(65535, 65535)).unwrap()
            })
        },
        code: 1,
        needles: &["0.png", "memory limit"],
    },
    Case {
        name: "PNG header claiming 100000 pixels wide",
        setup: |d| {
            ps_with(d, |d| {
                std::fs::write(d.join("0.png"), lying_png(100_000, 1)).unwrap()
            })
        },
        code: 1,
        needles: &["0.png", "100000x1 pixels", "at most 65535"],
    },
    Case {
        name: "PNG header of zero width",
        setup: |d| {
            ps_with(d, |d| {
                std::fs::write(d.join("0.png"), lying_png(0, 6)).unwrap()
            })
        },
        code: 1,
        needles: &["0.png", "dimensions"],
    },
    Case {
        name: "text file named .png",
        setup: |d| {
            ps_with(d, |d| {
                std::fs::write(d.join("2.png"), b"hello, world\n").unwrap()
            })
        },
        code: 1,
        needles: &["2.png", "cannot decode"],
    },
    Case {
        name: "JPEG content under a .png name decodes by its content",
        setup: |d| {
            ps_with(d, |d| {
                image::GrayImage::from_pixel(8, 6, image::Luma([120]))
                    .save_with_format(d.join("1.png"), image::ImageFormat::Jpeg)
                    .unwrap();
            })
        },
        code: 0,
        needles: &[],
    },
    Case {
        name: "PGM with maxval 0",
        setup: |d| {
            ps_with(d, |d| {
                std::fs::write(d.join("0.pgm"), b"P5\n8 6\n0\n").unwrap();
                std::fs::remove_file(d.join("0.png")).unwrap();
                std::fs::write(
                    d.join("lights.txt"),
                    "0.pgm 0 0 1\n1.png 0.5 0 1\n2.png 0 0.5 1\n",
                )
                .unwrap();
            })
        },
        code: 1,
        needles: &["0.pgm"],
    },
    Case {
        name: "truncated 16-bit PGM",
        setup: |d| {
            ps_with(d, |d| {
                std::fs::write(d.join("0.pgm"), b"P5\n8 6\n65535\n\x01\x02\x03").unwrap();
                std::fs::remove_file(d.join("0.png")).unwrap();
                std::fs::write(
                    d.join("lights.txt"),
                    "0.pgm 0 0 1\n1.png 0.5 0 1\n2.png 0 0.5 1\n",
                )
                .unwrap();
            })
        },
        code: 1,
        needles: &["0.pgm"],
    },
    Case {
        name: "zero-byte EXR",
        setup: |d| {
            let p = d.join("n.exr");
            std::fs::write(&p, b"").unwrap();
            vec![
                "integrate".into(),
                p.into(),
                "-o".into(),
                d.join("out").into(),
            ]
        },
        code: 2,
        needles: &["n.exr"],
    },
    Case {
        name: "truncated EXR",
        setup: |d| {
            let p = d.join("n.exr");
            exr(&p, 0.5);
            let b = std::fs::read(&p).unwrap();
            std::fs::write(&p, &b[..b.len() * 2 / 3]).unwrap();
            vec![
                "integrate".into(),
                p.into(),
                "-o".into(),
                d.join("out").into(),
            ]
        },
        code: 2,
        needles: &["n.exr"],
    },
    Case {
        name: "EXR header claiming 60000x60000",
        setup: |d| {
            let p = d.join("n.exr");
            exr(&p, 0.5);
            lie_about_exr_size(&p, 60_000, 60_000);
            vec![
                "integrate".into(),
                p.into(),
                "-o".into(),
                d.join("out").into(),
            ]
        },
        code: 2,
        needles: &["n.exr"],
    },
    Case {
        name: "integrate asked for an output of ps only",
        setup: |d| integrate_exr(d, 0.5, &["--outputs", "depth,albedo"]),
        code: 2,
        needles: &["--outputs", "\"albedo\"", "depth maps and the meshes only"],
    },
    Case {
        name: "normal map that is all NaN (float EXR)",
        setup: |d| integrate_exr(d, f32::NAN, &[]),
        code: 2,
        needles: &[
            "n.exr",
            "no pixel is a unit normal",
            "no finite non-zero vector",
        ],
    },
    Case {
        name: "normal map of infinities (float EXR)",
        setup: |d| integrate_exr(d, f32::INFINITY, &[]),
        code: 2,
        needles: &[
            "n.exr",
            "no pixel is a unit normal",
            "no finite non-zero vector",
        ],
    },
    Case {
        name: "normal map of vectors that are not unit length (float EXR)",
        setup: |d| integrate_exr(d, 0.5, &[]),
        code: 2,
        needles: &["n.exr", "lengths 0.866 to 0.866", "within 0.1 of 1"],
    },
    Case {
        name: "grey image as a normal map",
        setup: |d| {
            let p = d.join("n.png");
            png_grey(&p, 8, 6, 128);
            vec![
                "integrate".into(),
                p.into(),
                "-o".into(),
                d.join("out").into(),
            ]
        },
        code: 2,
        needles: &["n.png", "3 channels"],
    },
    Case {
        name: "decompression bomb: 20000x20000 zeros PNG (1.5 GiB decoded) under a 256 MiB limit",
        setup: |d| {
            let p = d.join("bomb.png");
            std::fs::write(&p, zero_png(20_000, 20_000)).unwrap();
            vec![
                "colour".into(),
                "convert".into(),
                p.into(),
                "--to".into(),
                "hsv".into(),
                "-o".into(),
                d.join("out").into(),
            ]
        },
        code: 1,
        needles: &["bomb.png", "memory limit"],
    },
    // Light files.
    Case {
        name: "lights.txt with an infinite intensity",
        setup: |d| {
            ps_with(d, |d| {
                std::fs::write(
                    d.join("lights.txt"),
                    "0.png 0 0 1 inf\n1.png 0.5 0 1 1\n2.png 0 0.5 1 1\n",
                )
                .unwrap()
            })
        },
        code: 1,
        needles: &["lights.txt", "line 1", "intensity"],
    },
    Case {
        name: "lights.txt with a zero intensity",
        setup: |d| {
            ps_with(d, |d| {
                std::fs::write(
                    d.join("lights.txt"),
                    "0.png 0 0 1 1\n1.png 0.5 0 1 0\n2.png 0 0.5 1 1\n",
                )
                .unwrap()
            })
        },
        code: 1,
        needles: &["lights.txt", "line 2"],
    },
    Case {
        name: "lights.txt with intensities on some lines only",
        setup: |d| {
            ps_with(d, |d| {
                std::fs::write(
                    d.join("lights.txt"),
                    "0.png 0 0 1 1\n1.png 0.5 0 1\n2.png 0 0.5 1 1\n",
                )
                .unwrap()
            })
        },
        code: 1,
        needles: &["lights.txt", "some lines"],
    },
    Case {
        name: "lights.txt listing an image twice",
        setup: |d| {
            ps_with(d, |d| {
                std::fs::write(
                    d.join("lights.txt"),
                    "0.png 0 0 1\n1.png 0.5 0 1\n2.png 0 0.5 1\n1.png 0.1 0.1 1\n",
                )
                .unwrap()
            })
        },
        code: 1,
        needles: &["lights.txt", "line 4", "listed twice"],
    },
    Case {
        name: "lights.txt with a zero direction",
        setup: |d| {
            ps_with(d, |d| {
                std::fs::write(
                    d.join("lights.txt"),
                    "0.png 0 0 0\n1.png 0.5 0 1\n2.png 0 0.5 1\n",
                )
                .unwrap()
            })
        },
        code: 1,
        needles: &["lights.txt", "line 1", "zero"],
    },
    Case {
        name: "lights.txt that is empty",
        setup: |d| ps_with(d, |d| std::fs::write(d.join("lights.txt"), "").unwrap()),
        code: 1,
        needles: &["lights.txt", "no lights"],
    },
    Case {
        name: "lights.txt that is not UTF-8",
        setup: |d| {
            ps_with(d, |d| {
                std::fs::write(d.join("lights.txt"), b"0.png 0 0 1\n\xff\xfe 1 0 1\n").unwrap()
            })
        },
        code: 1,
        needles: &["lights.txt"],
    },
    Case {
        name: "lights.txt with a byte-order mark",
        setup: |d| {
            ps_with(d, |d| {
                std::fs::write(
                    d.join("lights.txt"),
                    "\u{feff}0.png 0 0 1\n1.png 0.5 0 1\n2.png 0 0.5 1\n",
                )
                .unwrap()
            })
        },
        code: 0,
        needles: &[],
    },
    Case {
        name: "lights.txt listing a folder",
        setup: |d| {
            ps_with(d, |d| {
                std::fs::create_dir(d.join("sub.png")).unwrap();
                std::fs::write(
                    d.join("lights.txt"),
                    "0.png 0 0 1\n1.png 0.5 0 1\n2.png 0 0.5 1\nsub.png 1 1 1\n",
                )
                .unwrap();
            })
        },
        code: 1,
        needles: &["sub.png"],
    },
    // Masks and ground truth.
    Case {
        name: "corrupt mask.png",
        setup: |d| {
            ps_with(d, |d| {
                std::fs::write(d.join("mask.png"), b"\x89PNG\r\n\x1a\nxx").unwrap()
            })
        },
        code: 1,
        needles: &["mask.png"],
    },
    Case {
        name: "corrupt normals_gt.png",
        setup: |d| {
            ps_with(d, |d| {
                std::fs::write(d.join("normals_gt.png"), b"junk").unwrap()
            })
        },
        code: 1,
        needles: &["normals_gt.png"],
    },
    // Unreadable paths and names.
    Case {
        name: "dangling symbolic link as a dataset",
        setup: |d| {
            std::os::unix::fs::symlink(d.join("nowhere"), d.join("link")).unwrap();
            vec![
                "ps".into(),
                d.join("link").into(),
                "-o".into(),
                d.join("out").into(),
            ]
        },
        code: 1,
        needles: &["link", "no such folder"],
    },
    Case {
        name: "symbolic-link loop as an input",
        setup: |d| {
            std::os::unix::fs::symlink(d.join("b"), d.join("a")).unwrap();
            std::os::unix::fs::symlink(d.join("a"), d.join("b")).unwrap();
            vec![
                "integrate".into(),
                d.join("a").into(),
                "-o".into(),
                d.join("out").into(),
            ]
        },
        code: 2,
        needles: &["symbolic-link loop"],
    },
    Case {
        name: "a file given as a dataset folder",
        setup: |d| {
            std::fs::write(d.join("f.txt"), b"x").unwrap();
            vec![
                "ps".into(),
                d.join("f.txt").into(),
                "-o".into(),
                d.join("out").into(),
            ]
        },
        code: 1,
        needles: &["f.txt", "not a folder"],
    },
    Case {
        name: "dataset folder with a non-UTF-8 name",
        setup: |d| {
            use std::os::unix::ffi::OsStringExt;
            let name = OsString::from_vec(b"scan-\xe9t\xe9".to_vec());
            dataset(&d.join(&name));
            vec![
                "ps".into(),
                d.join(&name).into(),
                "-o".into(),
                d.join("out").into(),
                "-q".into(),
            ]
        },
        code: 0,
        needles: &[],
    },
    Case {
        name: "image with a non-UTF-8 name",
        setup: |d| {
            use std::os::unix::ffi::OsStringExt;
            let p = d.join(OsString::from_vec(b"caf\xe9.png".to_vec()));
            rgb_png(&p, [200, 100, 50]);
            vec![
                "constancy".into(),
                "correct".into(),
                p.into(),
                "-o".into(),
                d.join("out").into(),
                "-q".into(),
            ]
        },
        code: 0,
        needles: &[],
    },
    // Layouts whose names do not parse.
    Case {
        name: "exercise file whose light does not parse",
        setup: |d| {
            let e = d.join("ex");
            std::fs::create_dir(&e).unwrap();
            for n in [
                "Sphere_0_0.png",
                "Sphere_1_0.png",
                "Sphere_0_1.png",
                "Sphere_abc_1.0.png",
            ] {
                png_grey(&e.join(n), 8, 6, 90);
            }
            vec!["ps".into(), e.into(), "-o".into(), d.join("out").into()]
        },
        code: 1,
        needles: &["Sphere_abc_1.0.png", "do not parse"],
    },
    Case {
        name: "two exercise objects in one folder",
        setup: |d| {
            let e = d.join("ex");
            std::fs::create_dir(&e).unwrap();
            for n in [
                "Sphere_0_0.png",
                "Sphere_1_0.png",
                "Sphere_0_1.png",
                "Monkey_0_0.png",
            ] {
                png_grey(&e.join(n), 8, 6, 90);
            }
            vec!["ps".into(), e.into(), "-o".into(), d.join("out").into()]
        },
        code: 1,
        needles: &["Monkey (1 images)", "Sphere (3 images)"],
    },
    Case {
        name: "Yale name with elevation E+999",
        setup: |d| {
            let e = d.join("yale");
            std::fs::create_dir(&e).unwrap();
            for n in [
                "s_P00A+000E+00",
                "s_P00A+020E+10",
                "s_P00A-020E+10",
                "s_P00A+000E+999",
            ] {
                png_grey(&e.join("t.png"), 8, 6, 90);
                std::fs::rename(e.join("t.png"), e.join(format!("{n}.pgm"))).unwrap();
            }
            vec!["ps".into(), e.into(), "-o".into(), d.join("out").into()]
        },
        code: 1,
        needles: &["s_P00A+000E+999.pgm", "elevation"],
    },
    Case {
        name: "two Yale subjects in one folder",
        setup: |d| {
            let e = d.join("yale");
            std::fs::create_dir(&e).unwrap();
            for n in [
                "a_P00A+000E+00",
                "a_P00A+020E+10",
                "a_P00A-020E+10",
                "b_P00A+000E+20",
            ] {
                png_grey(&e.join("t.png"), 8, 6, 90);
                std::fs::rename(e.join("t.png"), e.join(format!("{n}.pgm"))).unwrap();
            }
            vec!["ps".into(), e.into(), "-o".into(), d.join("out").into()]
        },
        code: 1,
        needles: &["2 subjects", "b (1 images)"],
    },
    // DiLiGenT files.
    Case {
        name: "DiLiGenT Normal_gt.mat that is not a MAT-file",
        setup: |d| {
            ps_with(d, |d| {
                std::fs::remove_file(d.join("lights.txt")).unwrap();
                std::fs::write(d.join("filenames.txt"), "0.png\n1.png\n2.png\n").unwrap();
                std::fs::write(d.join("light_directions.txt"), "0 0 1\n0.5 0 1\n0 0.5 1\n")
                    .unwrap();
                std::fs::write(d.join("Normal_gt.mat"), b"MATLAB? no").unwrap();
            })
        },
        code: 1,
        needles: &["Normal_gt.mat", "MAT-file"],
    },
    Case {
        name: "DiLiGenT Normal_gt.mat zip bomb (512 MiB of zeros) under a 256 MiB limit",
        setup: |d| {
            ps_with(d, |d| {
                std::fs::remove_file(d.join("lights.txt")).unwrap();
                std::fs::write(d.join("filenames.txt"), "0.png\n1.png\n2.png\n").unwrap();
                std::fs::write(d.join("light_directions.txt"), "0 0 1\n0.5 0 1\n0 0.5 1\n")
                    .unwrap();
                mat_bomb(&d.join("Normal_gt.mat"), 512);
            })
        },
        code: 1,
        needles: &["Normal_gt.mat", "memory limit"],
    },
    Case {
        name: "DiLiGenT filenames.txt listing an image twice",
        setup: |d| {
            ps_with(d, |d| {
                std::fs::remove_file(d.join("lights.txt")).unwrap();
                std::fs::write(d.join("filenames.txt"), "0.png\n1.png\n\n0.png\n2.png\n").unwrap();
                std::fs::write(
                    d.join("light_directions.txt"),
                    "0 0 1\n0.5 0 1\n0.1 0.1 1\n0 0.5 1\n",
                )
                .unwrap();
            })
        },
        code: 1,
        needles: &[
            "filenames.txt",
            "line 4",
            "0.png is listed twice (first on line 1)",
        ],
    },
    Case {
        name: "DiLiGenT light_intensities.txt with a negative value",
        setup: |d| {
            ps_with(d, |d| {
                std::fs::remove_file(d.join("lights.txt")).unwrap();
                std::fs::write(d.join("filenames.txt"), "0.png\n1.png\n2.png\n").unwrap();
                std::fs::write(d.join("light_directions.txt"), "0 0 1\n0.5 0 1\n0 0.5 1\n")
                    .unwrap();
                std::fs::write(d.join("light_intensities.txt"), "1 1 1\n1 -1 1\n1 1 1\n").unwrap();
            })
        },
        code: 1,
        needles: &["light_intensities.txt"],
    },
    // Honest results.
    Case {
        name: "an all-black dataset",
        setup: |d| {
            ps_with(d, |d| {
                for k in 0..3 {
                    png_grey(&d.join(format!("{k}.png")), 8, 6, 0);
                }
            })
        },
        code: 1,
        needles: &["no pixel could be solved"],
    },
    // Huge and impossible requests.
    Case {
        name: "render of 65535x65535",
        setup: |d| {
            let mut a = args(&["render", "--size", "65535", "-o"]);
            a.push(d.join("r").into());
            a
        },
        code: 2,
        needles: &["--size"],
    },
    Case {
        name: "render of 16000x16000 under 200 lights",
        setup: |d| {
            let mut a = args(&["render", "--size", "16000", "--lights", "200", "-o"]);
            a.push(d.join("r").into());
            a
        },
        code: 2,
        needles: &["memory limit"],
    },
    Case {
        name: "render with 10^9 lights",
        setup: |d| {
            let mut a = args(&["render", "--lights", "1000000000", "-o"]);
            a.push(d.join("r").into());
            a
        },
        code: 2,
        needles: &["--lights", "at most 100000"],
    },
    Case {
        name: "render with a negative light count",
        setup: |d| {
            let mut a = args(&["render", "--lights=-3", "-o"]);
            a.push(d.join("r").into());
            a
        },
        code: 2,
        needles: &["--lights"],
    },
    Case {
        name: "render with a NaN elevation",
        setup: |d| {
            let mut a = args(&["render", "--elevation", "nan", "-o"]);
            a.push(d.join("r").into());
            a
        },
        code: 2,
        needles: &["elevation"],
    },
    Case {
        name: "render with infinite noise",
        setup: |d| {
            let mut a = args(&["render", "--noise", "inf", "-o"]);
            a.push(d.join("r").into());
            a
        },
        code: 2,
        needles: &["noise"],
    },
    Case {
        name: "a million worker threads",
        setup: |d| {
            let mut a = args(&["--jobs", "1000000", "render", "-o"]);
            a.push(d.join("r").into());
            a
        },
        code: 2,
        needles: &["--jobs", "1 to 1024"],
    },
    Case {
        name: "zero worker threads",
        setup: |d| {
            let mut a = args(&["--jobs", "0", "render", "-o"]);
            a.push(d.join("r").into());
            a
        },
        code: 2,
        needles: &["--jobs"],
    },
    // Options out of their domain.
    Case {
        name: "ps --threshold nan",
        setup: |d| {
            let mut a = ps_with(d, |_| {});
            a.extend(args(&["--threshold", "nan"]));
            a
        },
        code: 2,
        needles: &["--threshold"],
    },
    Case {
        name: "ps --saturation below --threshold",
        setup: |d| {
            let mut a = ps_with(d, |_| {});
            a.extend(args(&["--threshold", "0.5", "--saturation", "0.2"]));
            a
        },
        code: 2,
        needles: &["--saturation 0.2", "--threshold"],
    },
    Case {
        name: "ps --method tukey --tukey-c 0",
        setup: |d| {
            let mut a = ps_with(d, |_| {});
            a.extend(args(&["--method", "tukey", "--tukey-c", "0"]));
            a
        },
        code: 2,
        needles: &["--tukey-c", "0"],
    },
    Case {
        name: "ps --method huber --huber-k nan",
        setup: |d| {
            let mut a = ps_with(d, |_| {});
            a.extend(args(&["--method", "huber", "--huber-k", "nan"]));
            a
        },
        code: 2,
        needles: &["--huber-k"],
    },
    Case {
        name: "ps --pitch -1",
        setup: |d| {
            let mut a = ps_with(d, |_| {});
            a.extend(args(&["--pitch=-1"]));
            a
        },
        code: 2,
        needles: &["--pitch"],
    },
    Case {
        name: "ps --k 0 is refused once, before any dataset (not per dataset)",
        setup: |d| {
            let mut a = ps_with(d, |_| {});
            a.extend(args(&["--k", "0", "--integrate", "average"]));
            a
        },
        code: 2,
        needles: &["--k 0"],
    },
    Case {
        name: "integrate --camera with a garbage K.txt",
        setup: |d| {
            let p = d.join("n.exr");
            exr(&p, 0.5);
            std::fs::write(d.join("K.txt"), "1 0 0\n0 one 0\n0 0 1\n").unwrap();
            vec![
                "integrate".into(),
                p.into(),
                "--camera".into(),
                d.join("K.txt").into(),
                "-o".into(),
                d.join("out").into(),
            ]
        },
        code: 2,
        needles: &["K.txt", "\"one\""],
    },
    Case {
        name: "integrate --intrinsics with a zero focal length",
        setup: |d| {
            let p = d.join("n.exr");
            exr(&p, 0.5);
            vec![
                "integrate".into(),
                p.into(),
                "--intrinsics".into(),
                "0,100,4,3".into(),
                "-o".into(),
                d.join("out").into(),
            ]
        },
        code: 2,
        needles: &["fx 0"],
    },
    // Colour, constancy, intrinsic inputs.
    Case {
        name: "colour convert of a grey image",
        setup: |d| {
            let p = d.join("g.png");
            png_grey(&p, 8, 6, 40);
            vec![
                "colour".into(),
                "convert".into(),
                p.into(),
                "--to".into(),
                "hsv".into(),
                "-o".into(),
                d.join("out").into(),
            ]
        },
        code: 1,
        needles: &["g.png", "RGB"],
    },
    Case {
        name: "colour convert --from names the --from option",
        setup: |d| {
            let p = d.join("c.png");
            rgb_png(&p, [1, 2, 3]);
            vec![
                "colour".into(),
                "convert".into(),
                p.into(),
                "--from".into(),
                "cmyk".into(),
                "--to".into(),
                "rgb".into(),
                "-o".into(),
                d.join("out").into(),
            ]
        },
        code: 2,
        needles: &["--from \"cmyk\""],
    },
    Case {
        name: "constancy correct of an all-black image",
        setup: |d| {
            let p = d.join("black.png");
            rgb_png(&p, [0, 0, 0]);
            vec![
                "constancy".into(),
                "correct".into(),
                p.into(),
                "-o".into(),
                d.join("out").into(),
            ]
        },
        code: 1,
        needles: &["black.png", "no usable pixel"],
    },
    Case {
        name: "constancy --p 0.5",
        setup: |d| {
            let p = d.join("c.png");
            rgb_png(&p, [100, 80, 60]);
            vec![
                "constancy".into(),
                "correct".into(),
                p.into(),
                "--method".into(),
                "shades-of-grey".into(),
                "--p".into(),
                "0.5".into(),
                "-o".into(),
                d.join("out").into(),
            ]
        },
        code: 2,
        needles: &["p", "0.5"],
    },
    Case {
        name: "constancy --black above --saturation",
        setup: |d| {
            let p = d.join("c.png");
            rgb_png(&p, [100, 80, 60]);
            vec![
                "constancy".into(),
                "correct".into(),
                p.into(),
                "--black".into(),
                "0.9".into(),
                "--saturation".into(),
                "0.5".into(),
                "-o".into(),
                d.join("out").into(),
            ]
        },
        code: 2,
        needles: &["--black", "--saturation"],
    },
    Case {
        name: "constancy evaluate with a .npy whose header claims 10^5 x 10^5 x 3",
        setup: |d| {
            let s = d.join("set");
            constancy_set(&s, |p| npy(p, "(100000, 100000, 3)", 64), &[0.3, 0.4, 0.3]);
            vec!["constancy".into(), "evaluate".into(), s.into()]
        },
        code: 2,
        needles: &["a.npy"],
    },
    Case {
        name: "constancy evaluate with a zero ground-truth illuminant",
        setup: |d| {
            let s = d.join("set");
            constancy_set(&s, |p| npy(p, "(4, 4, 3)", 192), &[0.0, 0.0, 0.0]);
            vec!["constancy".into(), "evaluate".into(), s.into()]
        },
        code: 2,
        needles: &["labels/a.npy"],
    },
    Case {
        name: "constancy evaluate of a folder without ground truth",
        setup: |d| {
            std::fs::create_dir(d.join("set")).unwrap();
            vec!["constancy".into(), "evaluate".into(), d.join("set").into()]
        },
        code: 2,
        needles: &["set", "no constancy dataset"],
    },
    Case {
        name: "intrinsic compose of different sizes",
        setup: |d| {
            rgb_png(&d.join("a.png"), [100, 80, 60]);
            png_grey(&d.join("s.png"), 9, 6, 200);
            vec![
                "intrinsic".into(),
                "compose".into(),
                "--albedo".into(),
                d.join("a.png").into(),
                "--shading".into(),
                d.join("s.png").into(),
                "-o".into(),
                d.join("out.png").into(),
            ]
        },
        code: 2,
        needles: &["a.png", "s.png"],
    },
    Case {
        name: "intrinsic recolour to 300,0,0",
        setup: |d| {
            rgb_png(&d.join("a.png"), [100, 80, 60]);
            png_grey(&d.join("s.png"), 8, 6, 200);
            vec![
                "intrinsic".into(),
                "recolour".into(),
                "--albedo".into(),
                d.join("a.png").into(),
                "--shading".into(),
                d.join("s.png").into(),
                "--colour".into(),
                "300,0,0".into(),
                "-o".into(),
                d.join("out").into(),
            ]
        },
        code: 2,
        needles: &["--colour"],
    },
];

#[test]
fn the_catalogue_holds() {
    let mut failures = Vec::new();
    for case in CASES {
        let tmp = tempfile::tempdir().unwrap();
        let argv = (case.setup)(tmp.path());
        let out = Command::cargo_bin("photoform")
            .unwrap()
            .args(&argv)
            // A low memory limit for the bomb cases (the others need far less).
            .env("PHOTOFORM_MAX_MEMORY", "256M")
            .timeout(TIMEOUT)
            .output()
            .unwrap();
        let code = out.status.code();
        let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
        // Shown with --nocapture, to read the messages.
        println!(
            "{:<70} exit {code:?}: {}",
            case.name,
            stderr.lines().next().unwrap_or("")
        );
        let mut problems = Vec::new();
        if code != Some(case.code) {
            problems.push(format!("exit {code:?}, expected {}", case.code));
        }
        if stderr.contains("panicked") || stderr.contains("RUST_BACKTRACE") {
            problems.push("panicked".into());
        }
        for n in case.needles {
            if !stderr.contains(n) {
                problems.push(format!("{n:?} not in the message"));
            }
        }
        if case.code != 0 {
            let lines: Vec<&str> = stderr.lines().collect();
            if lines.is_empty()
                || !lines.iter().all(|l| {
                    l.starts_with("photoform: error: ")
                        || l.starts_with("error: ")
                        || l.starts_with("Usage")
                        || l.is_empty()
                        || l.starts_with("For more")
                        || l.starts_with("  tip")
                })
            {
                problems.push("not a clear error line".into());
            }
            // A failed input leaves no output behind.
            let out_dir = tmp.path().join("out");
            if out_dir.is_dir() {
                let left: Vec<String> = std::fs::read_dir(&out_dir)
                    .unwrap()
                    .flatten()
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .collect();
                if !left.is_empty() {
                    problems.push(format!("left behind in out/: {left:?}"));
                }
            }
        }
        if !problems.is_empty() {
            failures.push(format!(
                "{}: {}\n    stderr: {stderr}",
                case.name,
                problems.join("; ")
            ));
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} cases failed:\n{}",
        failures.len(),
        CASES.len(),
        failures.join("\n")
    );
    assert!(CASES.len() >= 50, "{} cases", CASES.len());
}
