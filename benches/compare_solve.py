"""Side-by-side timing of photometric_stereo against numpy on the same data.

Usage: python benches/compare_solve.py [--repeat N]

One run, one machine: a rendered 512x612 scene under 96 lights (float32,
(n, h, w)), every pixel solved. numpy versions:
  * least squares "as usually written": G = pinv(V) @ I with V float64
    (numpy promotes the float32 images to float64);
  * least squares tuned: the same in float32 throughout;
  * shadow trick, vectorised: per-pixel A = Vᵀ diag(i²) V and b = Vᵀ diag(i²) i
    with einsum, then one batched np.linalg.solve.
Each includes albedo = |g| and normals = g / |g|. photoform is timed through
the Python call (conversion and call overhead included). The two sides
are timed interleaved, N rounds (each the best of 3 calls of each side): the
ratio printed is the median of the rounds' ratios, with their range.
"""

import argparse

import numpy as np

import photoform as pf
from timing import best, paired


def numpy_ls(images, v):
    n = images.shape[0]
    g = np.linalg.pinv(v) @ images.reshape(n, -1)
    rho = np.linalg.norm(g, axis=0)
    return rho, g / np.where(rho > 0, rho, 1)


def numpy_ls_f32(images, v):
    n = images.shape[0]
    g = np.linalg.pinv(v).astype(np.float32) @ images.reshape(n, -1)
    rho = np.linalg.norm(g, axis=0)
    return rho, g / np.where(rho > 0, rho, 1)


def numpy_shadow_trick(images, v):
    n = images.shape[0]
    i = images.reshape(n, -1).T  # (p, n)
    w = i * i
    a = np.einsum("pk,ki,kj->pij", w, v, v)
    b = np.einsum("pk,ki->pi", w * i, v)
    a += np.eye(3, dtype=a.dtype) * 1e-12  # keep all-dark pixels solvable
    g = np.linalg.solve(a, b[..., None])[..., 0]
    rho = np.linalg.norm(g, axis=1)
    return rho, g / np.where(rho > 0, rho, 1)[:, None]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=7,
                    help="interleaved rounds per comparison (each the best of 3 calls of each side)")
    args = ap.parse_args()
    scene = pf.render("bumps", size=(512, 612), n_lights=95, elevation=50.0)
    images, v = scene.images, scene.lights
    n, h, w = images.shape
    print(f"data: {n} images of {w}x{h}, float32, {images.nbytes / 1e6:.0f} MB; photoform {pf.__version__}, "
          f"{pf.get_num_threads()} threads")
    try:
        from threadpoolctl import threadpool_info

        blas = [f"{i['internal_api']} {i.get('version')} ({i['num_threads']} threads)"
                for i in threadpool_info() if i.get("user_api") == "blas"]
        print("numpy BLAS: " + (", ".join(blas) or "none found"))
    except ImportError:
        print("numpy BLAS: threadpoolctl not installed (pip install threadpoolctl to check it)")
    rows = [
        ("least-squares vs numpy pinv(V) @ I (float64)", lambda: numpy_ls(images, v),
         lambda: pf.photometric_stereo(images, v)),
        ("least-squares vs numpy float32", lambda: numpy_ls_f32(images, v),
         lambda: pf.photometric_stereo(images, v)),
        ("shadow-trick vs numpy einsum + batched solve", lambda: numpy_shadow_trick(images, v),
         lambda: pf.photometric_stereo(images, v, method="shadow-trick")),
    ]
    # Same answer first.
    rho, g = numpy_ls(images, v)
    out = pf.photometric_stereo(images, v)
    assert np.allclose(out.albedo.ravel(), rho, rtol=1e-4, atol=1e-5)
    # Interleaved rounds: the ratio is the median of the rounds' ratios (each
    # round the best of 3 calls of each side), with their range beside it;
    # the times are each side's best over all rounds.
    print(f"{'comparison':48s} {'numpy ms':>9s} {'photoform ms':>13s} {'ratio':>7s}  rounds' range")
    for name, ref, ours in rows:
        t_ref, t_ours, ratios = paired(ref, ours, args.repeat)
        print(f"{name:48s} {t_ref * 1e3:9.1f} {t_ours * 1e3:13.1f} {np.median(ratios):6.1f}x"
              f"  {min(ratios):.1f}-{max(ratios):.1f} over {len(ratios)}")
    t_thr = best(lambda: pf.photometric_stereo(images, v, method="threshold"), args.repeat)
    print(f"{'threshold (no numpy counterpart)':48s} {'':9s} {t_thr * 1e3:13.1f}")


if __name__ == "__main__":
    main()
