//! `photoform render` and `photoform demo`: synthetic datasets.

use crate::commands::ps::{PsConfig, process_dataset};
use crate::output::{Kind, OutDir};
use crate::{RenderArgs, Status, flag, say};
use anyhow::{Context, Result, bail};
use photoform::io::write_generic_dataset;
use photoform::photometric::{
    Albedo, Lights, Method, RenderOptions, Scene, Shape, SolveOptions, render, ring_lights,
};
use std::path::Path;

fn parse_size(s: &str) -> Result<(usize, usize)> {
    let bad = || anyhow::anyhow!("--size {s:?}: expected WxH or a single number");
    let (w, h) = match s.split_once(['x', 'X']) {
        Some((w, h)) => (
            w.trim().parse().map_err(|_| bad())?,
            h.trim().parse().map_err(|_| bad())?,
        ),
        None => {
            let v: usize = s.trim().parse().map_err(|_| bad())?;
            (v, v)
        }
    };
    if w == 0 || h == 0 || w > 16384 || h > 16384 {
        bail!("--size {s:?}: width and height must be in 1..=16384");
    }
    Ok((w, h))
}

pub(crate) fn run_render(r: &RenderArgs, force: bool) -> Result<Status> {
    let (w, h) = parse_size(&r.size)?;
    if ![8, 16, 32].contains(&r.bits) {
        bail!("--bits {}: expected 8, 16 or 32", r.bits);
    }
    if r.lights < 2 {
        bail!(
            "--lights {}: need at least 2 ring lights (plus the frontal one)",
            r.lights
        );
    }
    if !(r.elevation > 0.0 && r.elevation < 90.0) {
        bail!(
            "--elevation {}: expected (0, 90) degrees (at 90 every light is the view direction)",
            r.elevation
        );
    }
    let names = [
        ("noise", "--noise"),
        ("size", "--size"),
        ("n_lights", "--lights"),
        ("elevation", "--elevation"),
        ("bits", "--bits"),
        ("albedo", "--albedo"),
        ("specular", "--specular"),
        ("shininess", "--shininess"),
    ];
    let lights = ring_lights(r.lights, r.elevation, true).map_err(|e| flag(e, &names))?;
    let opts = RenderOptions {
        height: h,
        width: w,
        shape: Shape::from_name(&r.shape)?,
        albedo: r.albedo.parse::<Albedo>().map_err(|e| flag(e, &names))?,
        cast_shadows: r.cast_shadows,
        noise: r.noise,
        seed: r.seed,
        bits: (r.bits != 32).then_some(r.bits),
        specular: r.specular,
        shininess: r.shininess,
    };
    let mut out = OutDir::claim(&r.output, &[], "render", Kind::Result, force)?;
    let scene = render(&lights, &opts).map_err(|e| flag(e, &names))?;
    let stage = out.stage()?;
    write_scene(stage.path(), &scene, r.bits)?;
    out.commit_files(stage)?;
    say(&format!(
        "rendered {} {w}x{h} under {} lights -> {}",
        r.shape,
        lights.len(),
        r.output.display()
    ));
    Ok(Status::Success)
}

/// Writes a rendered scene as a generic-layout dataset (with its mask and
/// true normals) into `dir`.
fn write_scene(dir: &Path, scene: &Scene, bits: u8) -> Result<()> {
    write_generic_dataset(
        dir,
        scene.images.view(),
        &scene.lights,
        Some(scene.mask.view()),
        Some(scene.normals.view()),
        bits,
    )?;
    Ok(())
}

/// The demo scene: Gaussian bumps with a checker albedo under 13 lights,
/// attached and cast shadows, 16-bit quantisation.
pub fn demo_scene() -> Result<(Lights, RenderOptions)> {
    let lights = ring_lights(12, 40.0, true)?;
    let opts = RenderOptions {
        height: 256,
        width: 256,
        shape: Shape::Bumps,
        albedo: Albedo::Checker {
            cell: 32,
            a: 0.85,
            b: 0.45,
        },
        cast_shadows: true,
        noise: 0.0,
        seed: 1,
        bits: Some(16),
        ..Default::default()
    };
    Ok((lights, opts))
}

pub(crate) fn run_demo(path: &Path, quiet: bool, force: bool) -> Result<Status> {
    let mut out = OutDir::collection(path, &[], "demo", force)?;
    out.check_folder("scene")?;
    out.check_folder("results")?;
    let (lights, opts) = demo_scene()?;
    let scene = render(&lights, &opts)?;
    let stage = out.stage()?;
    write_scene(stage.path(), &scene, 16)?;
    let data = out.commit_folder(stage, "scene")?;
    say(&format!(
        "demo: rendered {}x{} Gaussian bumps, checker albedo, {} lights, cast shadows, 16-bit -> {}",
        opts.width,
        opts.height,
        lights.len(),
        data.display()
    ));
    let results = path.join("results");
    let stage = out.stage()?;
    let mut status = Status::Success;
    let mut lines = Vec::new();
    for method in Method::ALL {
        let cfg = PsConfig {
            solve: SolveOptions {
                method,
                ..Default::default()
            },
            ..PsConfig::default()
        };
        let dir = stage.path().join(method.name());
        std::fs::create_dir(&dir).map_err(|e| photoform::Error::io(&dir, e))?;
        let s =
            process_dataset(&data, &dir, &cfg).with_context(|| format!("demo with {method}"))?;
        let Some(err) = s.angular_error_deg else {
            status = Status::PartialFailure;
            continue;
        };
        lines.push(format!(
            "  {:<14} mean angular error {:7.3} deg, median {:7.3} deg, {} integrability outliers, {:5.0} ms -> {}",
            method.name(),
            err.mean,
            err.median,
            s.integrability_outliers,
            s.timings_ms.total,
            results.join(method.name()).display()
        ));
    }
    out.commit_folder(stage, "results")?;
    for l in lines {
        say(&l);
    }
    let _ = quiet;
    Ok(status)
}
