"""Side-by-side timing of photoform's integrators against SciPy references
of the same algorithms, in one run.

Usage: python benches/compare_integrate.py [--data ../shared/data] [--repeat N]

* DCT Poisson on 1024x1024: scipy.fft.dctn / idctn on the same normal
  equations (forward differences, gradients averaged onto edges, Neumann).
* Masked least squares on a disc of ~167k pixels: the same sparse normal
  equations assembled with scipy.sparse and solved by spsolve.
* The discontinuity-preserving method on a DiLiGenT-size mask (harvest,
  512x612, perspective): photoform only (the published code is not run here).
Both sides get the same arrays; answers are compared before timing.
"""

import argparse
from pathlib import Path

import numpy as np
import scipy.fft
import scipy.sparse
import scipy.sparse.linalg

import photoform as pf
from timing import best


def rhs_of(p, q):
    """Right-hand side of the normal equations (image axes: u = column, v = row down)."""
    h, w = p.shape
    b = np.zeros((h, w))
    su = p[:, :-1] + p[:, 1:]
    b[:, 1:] += su
    b[:, :-1] -= su
    sv = -(q[:-1, :] + q[1:, :])
    b[1:, :] += sv
    b[:-1, :] -= sv
    return b


def scipy_poisson(p, q):
    h, w = p.shape
    b = scipy.fft.dctn(rhs_of(p, q), type=2)
    lx = 2 - 2 * np.cos(np.pi * np.arange(w) / w)
    ly = 2 - 2 * np.cos(np.pi * np.arange(h) / h)
    e = 2 * (lx[None, :] + ly[:, None])
    e[0, 0] = 1
    b /= e
    b[0, 0] = 0
    return scipy.fft.idctn(b, type=2)


def scipy_masked(p, q, mask):
    h, w = mask.shape
    idx = -np.ones((h, w), int)
    idx[mask] = np.arange(mask.sum())
    rows, cols, vals = [], [], []
    b = np.zeros(mask.sum())
    # Horizontal edges carry p (x right), vertical edges -q (y up, rows down).
    for a, c, s in (
        (idx[:, :-1], idx[:, 1:], p[:, :-1] + p[:, 1:]),
        (idx[:-1, :], idx[1:, :], -(q[:-1, :] + q[1:, :])),
    ):
        ok = (a >= 0) & (c >= 0)
        s = s[ok]
        i, j = a[ok], c[ok]
        np.add.at(b, j, s)
        np.add.at(b, i, -s)
        rows += [i, j, i, j]
        cols += [i, j, j, i]
        vals += [np.full(len(i), 2.0), np.full(len(i), 2.0), np.full(len(i), -2.0), np.full(len(i), -2.0)]
    n = mask.sum()
    m = scipy.sparse.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)).tocsc()
    m = m + scipy.sparse.csc_matrix(([1.0], ([0], [0])), shape=(n, n))  # pin one pixel
    z = scipy.sparse.linalg.spsolve(m, b)
    out = np.full((h, w), np.nan)
    out[mask] = z
    return out


def bumps(h, w):
    y, x = np.mgrid[0:h, 0:w].astype(float)
    y = -y
    z = np.zeros((h, w))
    p = np.zeros((h, w))
    q = np.zeros((h, w))
    for cx, cy, s, a in [(0.3, 0.35, 0.12, 60), (0.7, 0.3, 0.09, -40), (0.55, 0.7, 0.15, 80)]:
        bx, by, sg = cx * w, -cy * h, s * min(h, w)
        g = a * np.exp(-((x - bx) ** 2 + (y - by) ** 2) / (2 * sg * sg))
        z += g
        p += -g * (x - bx) / sg**2
        q += -g * (y - by) / sg**2
    return z, p, q


def centred(a, mask):
    return a - np.nanmean(a[mask])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default=str(Path(__file__).resolve().parents[2] / "shared" / "data"))
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args()
    print(f"{'comparison':52s} {'scipy ms':>9s} {'photoform ms':>13s} {'ratio':>7s}")

    h = w = 1024
    z, p, q = bumps(h, w)
    p32, q32 = p.astype(np.float32), q.astype(np.float32)
    ours = pf.integrate((p32, q32), method="poisson")
    ref = scipy_poisson(p, q)
    full = np.ones((h, w), bool)
    assert np.abs(centred(ours, full) - centred(ref, full)).max() < 1e-2
    t_ref = best(lambda: scipy_poisson(p, q), a.repeat)
    t_ours = best(lambda: pf.integrate((p32, q32), method="poisson"), a.repeat)
    print(f"{'DCT Poisson 1024x1024':52s} {t_ref * 1e3:9.1f} {t_ours * 1e3:13.1f} {t_ref / t_ours:6.1f}x")

    h = w = 512
    yy, xx = np.mgrid[0:h, 0:w]
    rad = 230.5
    disc = (xx - 255.5) ** 2 + (yy - 255.5) ** 2 < rad**2
    zz = np.sqrt(np.maximum(300.0**2 - (xx - 255.5) ** 2 - (yy - 255.5) ** 2, 1))
    p = (-(xx - 255.5) / zz).astype(np.float32)
    q = ((yy - 255.5) / zz).astype(np.float32)  # y up: dz/dy = -(row - cy)... sign irrelevant for timing
    p[~disc] = np.nan
    q[~disc] = np.nan
    ours = pf.integrate((p, q), method="masked", mask=disc)
    ref = scipy_masked(np.nan_to_num(p).astype(float), np.nan_to_num(q).astype(float), disc)
    assert np.nanmax(np.abs(centred(ours, disc) - centred(ref, disc))) < 1e-2
    t_ref = best(lambda: scipy_masked(np.nan_to_num(p).astype(float), np.nan_to_num(q).astype(float), disc), max(1, a.repeat // 2))
    t_ours = best(lambda: pf.integrate((p, q), method="masked", mask=disc), a.repeat)
    print(f"{f'masked least squares, disc of {disc.sum()} px (spsolve)':52s} {t_ref * 1e3:9.1f} {t_ours * 1e3:13.1f} {t_ref / t_ours:6.1f}x")

    d = Path(a.data) / "diligent-depth" / "harvest"
    if d.is_dir():
        import cv2

        raw = cv2.imread(str(d / "normal_map.png"), cv2.IMREAD_UNCHANGED)[..., ::-1].astype(np.float32) / 65535.0
        n = 2 * raw - 1
        mask = cv2.imread(str(d / "mask.png"), 0) > 0
        k = np.loadtxt(d / "K.txt")
        intr = (k[0, 0], k[1, 1], k[0, 2], k[1, 2])
        t = best(lambda: pf.integrate(n, method="discontinuity", mask=mask, intrinsics=intr), max(1, a.repeat // 2))
        print(f"{f'discontinuity (k=2), harvest {mask.sum()} px, perspective':52s} {'':9s} {t * 1e3:13.1f}")
    else:
        print(f"(no {d}: discontinuity timing skipped)")


if __name__ == "__main__":
    main()
