"""Intrinsic images: compose / recolour on the exercise ball, decompositions
on a synthetic scene, and the LMSE against an independent numpy version of
the MIT reference definition."""

import subprocess

import cv2
import numpy as np
import pytest

import photoform as pf


def read(path):
    a = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert a is not None, path
    return a[..., ::-1].copy() if a.ndim == 3 else a


def lmse_numpy(correct, estimate, mask, window=20, step=10):
    """The MIT definition, written out directly (per channel)."""
    if correct.ndim == 2:
        correct, estimate = correct[..., None], estimate[..., None]
    m = mask.astype(np.float64)
    ssq = total = 0.0
    h, w = correct.shape[:2]
    for i in range(0, h - window + 1, step):
        for j in range(0, w - window + 1, step):
            mc = m[i:i + window, j:j + window]
            for k in range(correct.shape[2]):
                c = correct[i:i + window, j:j + window, k].astype(np.float64)
                e = estimate[i:i + window, j:j + window, k].astype(np.float64)
                ee = np.sum(e * e * mc)
                alpha = np.sum(c * e * mc) / ee if ee > 1e-5 else 0.0
                ssq += np.sum(mc * (c - alpha * e) ** 2)
                total += np.sum(mc * c * c)
    return ssq / total


def scene(h=80, w=100, seed=0):
    """Piecewise-constant albedo (blocks of random colours) x smooth shading."""
    rng = np.random.default_rng(seed)
    blocks = rng.uniform(0.15, 0.95, (4, 5, 3)).astype(np.float32)
    albedo = np.repeat(np.repeat(blocks, h // 4, 0), w // 5, 1)
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    shading = (0.25 + 0.75 * (0.5 + 0.5 * np.sin(x / 17.0) * np.cos(y / 23.0))).astype(np.float32)
    return albedo, shading, albedo * shading[..., None]


def test_ball_compose_and_recolour(data, cli, tmp_path):
    d = data / "cv1" / "intrinsic_images"
    albedo, shading, ball = read(d / "ball_albedo.png"), read(d / "ball_shading.png"), read(d / "ball.png")
    assert ball.dtype == np.uint16
    f = pf.compose(albedo.astype(np.float32) / 255, shading.astype(np.float32) / 255)
    err = np.abs(f - ball / 65535.0)
    print(f"ball compose: mean {err.mean():.3e} max {err.max():.3e}")
    assert err.max() <= 3.5e-3 and err.mean() <= 5e-4
    # Integer inputs keep their precision; 16-bit stays 16-bit.
    c8 = pf.compose(albedo, shading)
    assert c8.dtype == np.uint8 and np.abs(c8 / 255.0 - f).max() <= 0.5 / 255 + 1e-6
    c16 = pf.compose(albedo.astype(np.uint16) * 257, shading)
    assert c16.dtype == np.uint16 and np.abs(c16 / 65535.0 - f).max() <= 0.5 / 65535 + 1e-6
    # The true colour, within one level, and the pure-green version.
    colour = pf.dominant_colour(albedo)
    assert np.abs(colour * 255 - [184, 141, 108]).max() <= 1
    new, old, image = pf.recolour(albedo, (0.0, 1.0, 0.0), shading=shading)
    assert new.dtype == np.uint8
    inside = albedo.sum(-1) > 0
    assert (new[inside] == [0, 255, 0]).all() and (new[~inside] == 0).all()
    assert (image[..., 0] == 0).all() and (image[..., 2] == 0).all() and image[..., 1].max() > 100
    # The CLI finds the same colour and writes the side-by-side picture.
    out = subprocess.run(
        [str(cli), "intrinsic", "recolour", "--albedo", str(d / "ball_albedo.png"),
         "--shading", str(d / "ball_shading.png"), "--colour", "0,255,0", "-o", str(tmp_path)],
        capture_output=True, text=True, check=True).stdout
    assert "184.0 141.0 108.0" in out, out
    side = read(tmp_path / "side_by_side.png")
    assert side.shape[1] == 2 * albedo.shape[1] + 8
    out = subprocess.run(
        [str(cli), "intrinsic", "compose", "--albedo", str(d / "ball_albedo.png"), "--shading",
         str(d / "ball_shading.png"), "--original", str(d / "ball.png"), "-o", str(tmp_path / "b.png"), "--bits", "16"],
        capture_output=True, text=True, check=True).stdout
    assert "mean abs error 4.4" in out, out
    assert read(tmp_path / "b.png").dtype == np.uint16


def test_lmse_matches_numpy_and_its_properties():
    rng = np.random.default_rng(1)
    c = rng.random((47, 61, 3)).astype(np.float32)
    e = (c + 0.3 * rng.random(c.shape)).astype(np.float32)
    mask = rng.random((47, 61)) > 0.2
    assert pf.lmse(c, e, mask=mask) == pytest.approx(lmse_numpy(c, e, mask), rel=1e-9)
    g = c[..., 0]
    assert pf.lmse(g, e[..., 0]) == pytest.approx(lmse_numpy(g, e[..., 0], np.ones(g.shape, bool)), rel=1e-9)
    assert pf.lmse(c, c) == 0.0
    assert pf.lmse(c, 7.5 * c) < 1e-12
    assert pf.lmse(c, np.zeros_like(c)) == pytest.approx(1.0)
    with pytest.raises(pf.ShapeError):
        pf.lmse(c, c[:-1])
    with pytest.raises(pf.ShapeError):
        pf.lmse(c[:10], c[:10])  # smaller than one window


def test_decompositions_on_a_synthetic_scene():
    albedo, shading, image = scene()
    full = np.ones(shading.shape, bool)

    def score(s, a):
        return 0.5 * lmse_numpy(shading, s, full) + 0.5 * lmse_numpy(albedo, a, full)

    baselines = {"all-shading": score(image.mean(-1), np.ones_like(albedo)),
                 "all-albedo": score(np.ones_like(shading), image)}
    a, s = pf.decompose(image, "retinex")
    assert a.shape == albedo.shape and s.shape == shading.shape
    r = score(s, a)
    print(f"LMSE score: {baselines}, retinex {r:.2e}")
    assert r < 0.1 * min(baselines.values())
    np.testing.assert_allclose(pf.compose(a, s), image, atol=1e-4)
    # Zero and negative values are raised to the floor: finite results.
    bad = image.copy()
    bad[0, 0] = 0
    bad[1, 1] = -1
    a, s = pf.decompose(bad, "retinex")
    assert np.isfinite(a).all() and np.isfinite(s).all()
    # Weiss on a stack under moving light, photometric stereo on a rendered scene.
    sc = pf.render("sphere", size=64, n_lights=8)
    imgs = np.asarray(sc.images, np.float32)
    a, s = pf.decompose(imgs, "ps", lights=sc.lights, mask=sc.mask)
    assert s.shape == imgs.shape[:3]
    m = np.asarray(sc.mask, bool)
    for i in range(imgs.shape[0]):
        recon = a[..., 0] * s[i] if a.shape[-1] == 1 else (a * s[i][..., None]).mean(-1)
        truth = imgs[i] if imgs.ndim == 3 else imgs[i].mean(-1)
        assert np.abs(recon - truth)[m].max() < 1e-3
    a, s = pf.decompose(imgs, "weiss", mask=sc.mask)
    assert s.shape == imgs.shape[:3] and np.isfinite(a).all() and s.max() == pytest.approx(1.0)
    with pytest.raises(pf.ParameterError, match="lights"):
        pf.decompose(imgs, "ps")
    with pytest.raises(pf.ParameterError, match="method"):
        pf.decompose(image, "magic")
    with pytest.raises(pf.ShapeError):
        pf.compose(albedo, shading[:-1])
    with pytest.raises(pf.PhotoformError, match="no pixel"):
        pf.decompose(image, "retinex", mask=np.zeros(shading.shape, bool))
