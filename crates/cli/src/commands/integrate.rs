//! `photoform integrate`: a normal map to depth, a mesh and a shaded picture.

use crate::commands::ps::{CAMERA_FLAGS, Outputs, mesh_pixels, surface_note, write_surface};
use crate::output::{Kind, OutDir};
use crate::{CameraArgs, IntegrateArgs, Status, flag, say};
use anyhow::{Result, bail};
use photoform::integrate::{Camera, IntegrateOptions, Integration, Intrinsics};
use std::path::Path;

impl CameraArgs {
    pub(crate) fn camera(&self) -> Result<Camera> {
        parse_camera(
            self.intrinsics.as_deref(),
            self.camera.as_deref(),
            self.pitch,
        )
    }
}

pub(crate) fn run_integrate(a: &IntegrateArgs, force: bool) -> Result<Status> {
    use photoform::integrate::depth_from_normals;
    use photoform::io::{ReadOptions, read_image, read_mask, read_normal_map};
    let method: Integration = a.method.parse()?;
    let camera = a.cam.camera()?;
    let opts = IntegrateOptions {
        method,
        camera,
        k: a.cam.k,
        ..Default::default()
    };
    opts.check().map_err(|e| flag(e, CAMERA_FLAGS))?;
    let outputs = Outputs::parse_surface(a.outputs.as_deref(), a.no_mesh)?;
    let mut inputs = vec![a.normals.as_path()];
    inputs.extend(a.mask.as_deref());
    inputs.extend(a.colours.as_deref());
    inputs.extend(a.cam.camera.as_deref());
    let mut out = OutDir::claim(&a.output, &inputs, "integrate", Kind::Result, force)?;
    let t0 = std::time::Instant::now();
    let normals = read_normal_map(&a.normals, a.directx)?;
    let (h, w, _) = normals.dim();
    let mask = match &a.mask {
        Some(p) => {
            let m = read_mask(p)?;
            if m.dim() != (h, w) {
                bail!(
                    "{}: mask is {}x{}, the normal map {} is {w}x{h}",
                    p.display(),
                    m.ncols(),
                    m.nrows(),
                    a.normals.display()
                );
            }
            Some(m)
        }
        None => None,
    };
    let colours = match &a.colours {
        Some(p) => {
            let img = read_image(p, &ReadOptions::default())?.data;
            if (img.dim().0, img.dim().1) != (h, w) {
                bail!(
                    "{}: colours are {}x{}, the normal map is {w}x{h}",
                    p.display(),
                    img.dim().1,
                    img.dim().0
                );
            }
            Some(img)
        }
        None => None,
    };
    let t = std::time::Instant::now();
    let surface = depth_from_normals(normals.view(), mask.as_ref().map(|m| m.view()), &opts)?;
    let t_integrate = t.elapsed().as_secs_f64() * 1e3;
    let stage = out.stage()?;
    write_surface(
        stage.path(),
        &surface,
        Some(normals.view()),
        colours.as_ref().map(|c| c.view()),
        &camera,
        &outputs,
        true,
    )?;
    let note = surface_note(&surface, &outputs);
    let pixels = surface.mask.iter().filter(|&&m| m).count();
    let summary = serde_json::json!({
        "normals": a.normals.display().to_string(),
        "width": w,
        "height": h,
        "method": method.name(),
        "camera": match camera {
            Camera::Orthographic { pixel_pitch } => serde_json::json!({"model": "orthographic", "pixel_pitch": pixel_pitch}),
            Camera::Perspective(k) => serde_json::json!({"model": "perspective", "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy}),
        },
        "k": a.cam.k,
        "pixels": pixels,
        "components": surface.components,
        "iterations": surface.iterations,
        "outputs": outputs.surface_names(mesh_pixels(&surface)).into_iter().chain(["summary.json".to_string()]).collect::<Vec<_>>(),
        "timings_ms": {"integrate": t_integrate, "total": t0.elapsed().as_secs_f64() * 1e3},
    });
    let path = stage.path().join("summary.json");
    std::fs::write(&path, serde_json::to_string_pretty(&summary)? + "\n")
        .map_err(|e| photoform::Error::io(&path, e))?;
    out.commit_files(stage)?;
    say(&format!(
        "{}: {} pixels in {} component(s) integrated ({}, {:.0} ms) -> {}",
        a.normals.display(),
        pixels,
        surface.components,
        method.name(),
        t_integrate,
        a.output.display()
    ));
    if let Some(note) = note {
        say(&format!("{}: {note}", a.normals.display()));
    }
    Ok(Status::Success)
}

/// The camera from `--intrinsics fx,fy,cx,cy` or `--camera K.txt`, else
/// orthographic with `pitch`.
pub(crate) fn parse_camera(
    intrinsics: Option<&str>,
    k_file: Option<&Path>,
    pitch: f64,
) -> Result<Camera> {
    if let Some(s) = intrinsics {
        return Ok(Camera::Perspective(
            Intrinsics::from_list(s).map_err(|e| flag(e, &[("intrinsics", "--intrinsics")]))?,
        ));
    }
    if let Some(path) = k_file {
        let text = photoform::io::read_text(path)?;
        return Ok(Camera::Perspective(Intrinsics::from_text(&text, path)?));
    }
    let cam = Camera::Orthographic { pixel_pitch: pitch };
    if !(pitch > 0.0 && pitch.is_finite()) {
        bail!("--pitch {pitch}: expected a positive number");
    }
    Ok(cam)
}
