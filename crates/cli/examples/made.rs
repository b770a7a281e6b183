use photoform::integrate::*;
use photoform::io::*;
use std::path::Path;
use std::time::Instant;
fn main() {
    let root = Path::new("/work/shared/data/diligent-depth");
    let methods: Vec<Integration> = std::env::args().nth(1).map(|m| vec![m.parse().unwrap()]).unwrap_or(Integration::ALL.to_vec());
    let k: f64 = std::env::args().nth(2).map(|v| v.parse().unwrap()).unwrap_or(2.0);
    for obj in ["bear", "buddha", "cow", "harvest", "pot1"] {
        let d = root.join(obj);
        let n = read_normal_map(&d.join("normal_map.png"), false).unwrap();
        let m = read_mask(&d.join("mask.png")).unwrap();
        let kt = std::fs::read_to_string(d.join("K.txt")).unwrap();
        let v: Vec<f64> = kt.split_whitespace().map(|x| x.parse().unwrap()).collect();
        let intr = Intrinsics::from_matrix([[v[0], v[1], v[2]], [v[3], v[4], v[5]], [v[6], v[7], v[8]]]).unwrap();
        let gt = read_npy(&d.join("depth_gt.npy")).unwrap();
        for &method in &methods {
            let t = Instant::now();
            let tol: f64 = std::env::var("TOL").ok().map(|v| v.parse().unwrap()).unwrap_or(1e-4);
            let cgt: f64 = std::env::var("CGTOL").ok().map(|v| v.parse().unwrap()).unwrap_or(1e-3);
            let opts = IntegrateOptions { method, camera: Camera::Perspective(intr), k, tolerance: tol, cg_tolerance: cgt, ..Default::default() };
            let s = depth_from_normals(n.view(), Some(m.view()), &opts).unwrap();
            let el = t.elapsed().as_secs_f64();
            let mut ratios = vec![]; let mut pairs = vec![];
            for ((r, c), &e) in s.depth.indexed_iter() {
                let g = gt[[r, c]];
                if m[[r, c]] && e.is_finite() && g.is_finite() { ratios.push(g / e as f64); pairs.push((e as f64, g)); }
            }
            ratios.sort_by(f64::total_cmp);
            let sc = ratios[ratios.len() / 2];
            let made = pairs.iter().map(|(e, g)| (sc * e - g).abs()).sum::<f64>() / pairs.len() as f64;
            println!("{obj:8} {:18} MADE {made:7.3} mm  px {:6} iters {:3} {:.2}s", method.name(), pairs.len(), s.iterations, el);
        }
    }
}
