//! The geometry of an integrated surface: its 3-d points, normals, a shaded
//! picture and a triangle mesh.
//!
//! One vertex per valid pixel, two triangles per 2x2 cell whose four pixels
//! are all valid, wound counter-clockwise seen from the camera, in the frame
//! x right, y up, z towards the camera:
//! - orthographic: `(column · pitch, -row · pitch, height)`;
//! - perspective (depth `Z` along the optical axis):
//!   `(Z (u - cx)/fx, -Z (v - cy)/fy, -Z)`.

use crate::camera::Camera;
use crate::error::{Error, Result};
use ndarray::{Array2, ArrayView2, ArrayView3};

/// A triangle mesh with per-vertex normals and colours.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    /// Positions.
    pub vertices: Vec<[f32; 3]>,
    /// Unit normals, one per vertex.
    pub normals: Vec<[f32; 3]>,
    /// 8-bit RGB colours, one per vertex.
    pub colours: Vec<[u8; 3]>,
    /// Vertex indices, counter-clockwise from the front.
    pub faces: Vec<[u32; 3]>,
}

/// The 3-d point of pixel `(r, c)` with depth value `z` (see the module docs).
pub fn point(r: usize, c: usize, z: f32, camera: &Camera) -> [f32; 3] {
    match *camera {
        Camera::Orthographic { pixel_pitch } => {
            let s = pixel_pitch as f32;
            [c as f32 * s, -(r as f32) * s, z]
        }
        Camera::Perspective(k) => {
            let zd = z as f64;
            [
                (zd * (c as f64 - k.cx) / k.fx) as f32,
                (-zd * (r as f64 - k.cy) / k.fy) as f32,
                -z,
            ]
        }
    }
}

/// Unit normals of the surface `depth` from its neighbouring points (one-sided
/// at the edges); NaN where a pixel has no neighbour on an axis.
pub fn normals_from_depth(depth: ArrayView2<'_, f32>, camera: &Camera) -> ndarray::Array3<f32> {
    let (h, w) = depth.dim();
    let mut out = ndarray::Array3::from_elem((h, w, 3), f32::NAN);
    let p = |r: usize, c: usize| {
        let z = depth[[r, c]];
        z.is_finite().then(|| point(r, c, z, camera))
    };
    for r in 0..h {
        for c in 0..w {
            let Some(centre) = p(r, c) else { continue };
            let l = if c > 0 { p(r, c - 1) } else { None };
            let rt = if c + 1 < w { p(r, c + 1) } else { None };
            let up = if r > 0 { p(r - 1, c) } else { None };
            let dn = if r + 1 < h { p(r + 1, c) } else { None };
            let dx = match (l, rt) {
                (Some(a), Some(b)) => [b[0] - a[0], b[1] - a[1], b[2] - a[2]],
                (None, Some(b)) => [b[0] - centre[0], b[1] - centre[1], b[2] - centre[2]],
                (Some(a), None) => [centre[0] - a[0], centre[1] - a[1], centre[2] - a[2]],
                (None, None) => continue,
            };
            let dy = match (dn, up) {
                (Some(a), Some(b)) => [b[0] - a[0], b[1] - a[1], b[2] - a[2]],
                (None, Some(b)) => [b[0] - centre[0], b[1] - centre[1], b[2] - centre[2]],
                (Some(a), None) => [centre[0] - a[0], centre[1] - a[1], centre[2] - a[2]],
                (None, None) => continue,
            };
            // dx points right, dy points up: dx × dy faces the camera.
            let n = [
                dx[1] * dy[2] - dx[2] * dy[1],
                dx[2] * dy[0] - dx[0] * dy[2],
                dx[0] * dy[1] - dx[1] * dy[0],
            ];
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            if len > 0.0 {
                for k in 0..3 {
                    out[[r, c, k]] = n[k] / len;
                }
            }
        }
    }
    out
}

/// A grey Lambertian rendering of the surface for a quick look: light from
/// the upper left, in front; background 0.
pub fn shaded_depth(depth: ArrayView2<'_, f32>, camera: &Camera) -> Array2<f32> {
    let n = normals_from_depth(depth, camera);
    let l = [-0.4f32, 0.5, 0.768];
    let len = (l[0] * l[0] + l[1] * l[1] + l[2] * l[2]).sqrt();
    Array2::from_shape_fn(depth.dim(), |(r, c)| {
        let s = (n[[r, c, 0]] * l[0] + n[[r, c, 1]] * l[1] + n[[r, c, 2]] * l[2]) / len;
        if s.is_finite() {
            0.1 + 0.9 * s.max(0.0)
        } else {
            0.0
        }
    })
}

/// Builds a mesh from `depth` (NaN = no vertex), placed by `camera`.
///
/// `normals` (`(h, w, 3)`) gives the vertex normals (else they come from the
/// surface's neighbouring points); `colours` (`(h, w, 1 or 3)`, in [0, 1])
/// gives the vertex colours (else mid grey).
///
/// # Errors
/// [`Error::Shape`] if the maps differ in size, [`Error::Empty`] if no depth
/// is finite.
pub fn mesh_from_depth(
    depth: ArrayView2<'_, f32>,
    normals: Option<ArrayView3<'_, f32>>,
    colours: Option<ArrayView3<'_, f32>>,
    camera: &Camera,
) -> Result<Mesh> {
    let (h, w) = depth.dim();
    if let Some(n) = &normals
        && n.dim() != (h, w, 3)
    {
        return Err(Error::shape(
            "normals",
            format!("({h}, {w}, 3)"),
            format!("{:?}", n.shape()),
        ));
    }
    if let Some(c) = &colours
        && (c.dim().0, c.dim().1) != (h, w)
    {
        return Err(Error::shape(
            "colours",
            format!("({h}, {w}, c)"),
            format!("{:?}", c.shape()),
        ));
    }
    let mut index = vec![u32::MAX; h * w];
    let mut mesh = Mesh::default();
    let fallback = normals_from_depth(depth, camera);
    for r in 0..h {
        for c in 0..w {
            let z = depth[[r, c]];
            if !z.is_finite() {
                continue;
            }
            index[r * w + c] = mesh.vertices.len() as u32;
            mesh.vertices.push(point(r, c, z, camera));
            let mut n = normals
                .as_ref()
                .map(|n| [n[[r, c, 0]], n[[r, c, 1]], n[[r, c, 2]]])
                .filter(|n| n.iter().all(|v| v.is_finite()))
                .unwrap_or_else(|| {
                    [
                        fallback[[r, c, 0]],
                        fallback[[r, c, 1]],
                        fallback[[r, c, 2]],
                    ]
                });
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            if len > 0.0 {
                n = n.map(|v| v / len);
            }
            mesh.normals.push(n);
            let col = colours.as_ref().map_or([0.5; 3], |img| {
                let k = img.dim().2;
                let at = |ch: usize| img[[r, c, if k == 3 { ch } else { 0 }]];
                [at(0), at(1), at(2)]
            });
            mesh.colours.push(col.map(|v| {
                if v.is_finite() {
                    (v.clamp(0.0, 1.0) * 255.0).round() as u8
                } else {
                    0
                }
            }));
        }
    }
    if mesh.vertices.is_empty() {
        return Err(Error::Empty(
            "mesh: the depth map has no finite value".into(),
        ));
    }
    for r in 0..h.saturating_sub(1) {
        for c in 0..w.saturating_sub(1) {
            let (a, b) = (index[r * w + c], index[r * w + c + 1]);
            let (d, e) = (index[(r + 1) * w + c], index[(r + 1) * w + c + 1]);
            if a == u32::MAX || b == u32::MAX || d == u32::MAX || e == u32::MAX {
                continue;
            }
            // a b / d e, y up: a -> d -> b and b -> d -> e are counter-clockwise.
            mesh.faces.push([a, d, b]);
            mesh.faces.push([b, d, e]);
        }
    }
    Ok(mesh)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn faces_only_inside_and_facing_the_camera() {
        let mut depth = Array2::from_elem((3, 3), 1.0f32);
        depth[[2, 2]] = f32::NAN;
        let m = mesh_from_depth(depth.view(), None, None, &Camera::default()).unwrap();
        assert_eq!(m.vertices.len(), 8);
        assert_eq!(m.faces.len(), 6); // three full cells
        for f in &m.faces {
            let [a, b, c] = f.map(|i| m.vertices[i as usize]);
            let cross_z = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
            assert!(cross_z > 0.0, "counter-clockwise seen from +z");
        }
        assert!(m.normals.iter().all(|n| (n[2] - 1.0).abs() < 1e-6));
        // A tilted plane z = 0.5 x: the fallback normals are (-0.5, 0, 1)/|.|.
        let plane = Array2::from_shape_fn((4, 4), |(_, c)| 0.5 * c as f32);
        let m = mesh_from_depth(plane.view(), None, None, &Camera::default()).unwrap();
        assert!(
            m.normals
                .iter()
                .all(|n| (n[0] + 0.5 / 1.25f32.sqrt()).abs() < 1e-5)
        );
        let s = shaded_depth(plane.view(), &Camera::default());
        assert!(s.iter().all(|&v| v > 0.1 && v <= 1.0));
    }
}
