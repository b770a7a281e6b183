"""photometric_stereo and friends against numpy references, every dtype and
layout, every bad input, and threads."""

import json
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import photoform as pf


def random_problem(rng, n=9, h=6, w=7, channels=None):
    v = rng.normal(size=(n, 3))
    v[:, 2] = np.abs(v[:, 2]) + 0.5
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    shape = (n, h, w) if channels is None else (n, h, w, channels)
    images = rng.random(shape).astype(np.float32)
    images[images < 0.15] = 0.0  # some "shadows"
    return images, v


def numpy_least_squares(images, lights):
    n = images.shape[0]
    g = np.linalg.pinv(lights) @ images.reshape(n, -1).astype(np.float64)
    return g.T.reshape(images.shape[1:] + (3,))


def numpy_shadow_trick(images, lights):
    n, h, w = images.shape
    i = images.reshape(n, -1).astype(np.float64).T  # (p, n)
    wgt = i * i
    a = np.einsum("pk,ki,kj->pij", wgt, lights, lights)
    b = np.einsum("pk,pk,ki->pi", wgt, i, lights)
    g = np.linalg.solve(a, b[..., None])[..., 0]
    return g.reshape(h, w, 3)


def split(g):
    rho = np.linalg.norm(g, axis=-1)
    return rho, g / rho[..., None]


@pytest.mark.parametrize("seed", range(5))
def test_least_squares_matches_numpy(seed):
    rng = np.random.default_rng(seed)
    images, lights = random_problem(rng)
    rho, n = split(numpy_least_squares(images, lights))
    out = pf.photometric_stereo(images, lights)
    np.testing.assert_allclose(out.albedo, rho, rtol=2e-5, atol=1e-6)
    np.testing.assert_allclose(out.normals, n, atol=2e-5)
    # Residual: RMS of V g - i over all lights.
    g = numpy_least_squares(images, lights)
    pred = np.einsum("kc,hwc->khw", lights, g)
    rms = np.sqrt(((pred - images) ** 2).mean(axis=0))
    np.testing.assert_allclose(out.residual, rms, rtol=1e-4, atol=1e-6)
    assert out.lights_used.dtype == np.uint16 and (out.lights_used == 9).all()


@pytest.mark.parametrize("seed", range(5))
def test_shadow_trick_matches_numpy(seed):
    rng = np.random.default_rng(100 + seed)
    images, lights = random_problem(rng, n=12)
    rho, n = split(numpy_shadow_trick(images, lights))
    out = pf.photometric_stereo(images, lights, method="shadow-trick")
    ok = out.mask
    assert ok.sum() > 0.9 * ok.size
    np.testing.assert_allclose(out.albedo[ok], rho[ok], rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(out.normals[ok], n[ok], atol=1e-4)
    np.testing.assert_array_equal(out.lights_used, (images > 0).sum(axis=0))


def test_threshold_drops_shadowed_and_saturated():
    scene = pf.render("sphere", size=48, n_lights=10, elevation=30.0)
    out = pf.photometric_stereo(scene.images, scene.lights, mask=scene.mask, method="threshold")
    err = pf.angular_error(out.normals, scene.normals, out.mask)
    assert pf.error_stats(err)["mean"] < 0.1
    ls = pf.photometric_stereo(scene.images, scene.lights, mask=scene.mask)
    assert pf.error_stats(pf.angular_error(ls.normals, scene.normals, out.mask))["mean"] > 1.0


def test_dtypes_scale_by_their_maximum():
    rng = np.random.default_rng(7)
    _, lights = random_problem(rng)
    u8 = rng.integers(1, 256, size=(9, 5, 6), dtype=np.uint8)
    u16 = (u8.astype(np.uint16) * 257).astype(np.uint16)
    ref = pf.photometric_stereo(u8.astype(np.float32) / 255.0, lights)
    for arr in (u8, u16, u8.astype(np.float64) / 255.0, (u8 / 255.0).tolist()):
        out = pf.photometric_stereo(arr, lights)
        np.testing.assert_allclose(out.albedo, ref.albedo, rtol=1e-5)
        np.testing.assert_allclose(out.normals, ref.normals, atol=1e-5)


@pytest.mark.parametrize("method", ["least-squares", "shadow-trick", "threshold", "trimmed", "cauchy"])
def test_integer_stacks_are_solved_in_place_with_the_float_copys_bits(method):
    # uint8 / uint16 arrays are read at their stored precision (no float copy
    # of the stack); the answer is the float copy's (v / 255, v / 65535).
    scene = pf.render("bumps", size=(24, 20), n_lights=12, elevation=50.0)
    grey = np.clip(scene.images, 0, 1)
    rgb = np.clip(grey[..., None] * np.array([1.0, 0.7, 0.4], np.float32), 0, 1)
    for imgs in (grey, rgb):
        u16 = np.round(imgs * 65535).astype(np.uint16)
        u8 = np.round(imgs * 255).astype(np.uint8)
        for arr, scale in ((u16, 65535.0), (u8, 255.0)):
            ref = pf.photometric_stereo(arr.astype(np.float32) / np.float32(scale), scene.lights, method=method)
            strided = np.repeat(arr, 2, axis=2)[:, :, ::2]
            assert not strided.flags["C_CONTIGUOUS"]
            flipped = np.ascontiguousarray(arr[:, ::-1])[:, ::-1]
            raw = np.frombuffer(b"\0" + arr.tobytes(), dtype=arr.dtype, offset=1)
            unaligned = raw.reshape(arr.shape) if arr.dtype == np.uint16 else arr
            assert arr.dtype != np.uint16 or not unaligned.flags["ALIGNED"]
            for a in (arr, strided, flipped, unaligned):
                out = pf.photometric_stereo(a, scene.lights, method=method)
                np.testing.assert_array_equal(out.normals, ref.normals)
                np.testing.assert_array_equal(out.albedo, ref.albedo)
                np.testing.assert_array_equal(out.mask, ref.mask)
    # With a mask: the same pixels as the float copy's masked solve.
    u16 = np.round(grey * 65535).astype(np.uint16)
    mask = np.zeros(grey.shape[1:], bool)
    mask[4:18, 3:15] = True
    ref = pf.photometric_stereo(u16.astype(np.float32) / np.float32(65535), scene.lights, mask=mask,
                                method=method)
    out = pf.photometric_stereo(u16, scene.lights, mask=mask, method=method)
    np.testing.assert_array_equal(out.normals, ref.normals)
    np.testing.assert_array_equal(out.mask, ref.mask)
    assert not out.mask[~mask].any()


def test_layouts_give_identical_results():
    rng = np.random.default_rng(8)
    images, lights = random_problem(rng, n=8, h=10, w=12)
    ref = pf.photometric_stereo(images, lights)
    fortran = np.asfortranarray(images)
    big = np.zeros((8, 20, 24), np.float32)
    big[:, ::2, ::2] = images
    strided = big[:, ::2, ::2]
    flipped = np.ascontiguousarray(images[:, ::-1, ::-1])[:, ::-1, ::-1]
    for arr in (fortran, strided, flipped):
        assert not arr.flags["C_CONTIGUOUS"]
        out = pf.photometric_stereo(arr, lights)
        np.testing.assert_array_equal(out.normals, ref.normals)
        np.testing.assert_array_equal(out.albedo, ref.albedo)
    # RGB, interleaved, per-channel albedo
    rgb = np.stack([images, 0.5 * images, 0.25 * images], axis=-1)
    out = pf.photometric_stereo(rgb, lights, colour="per-channel")
    assert out.albedo.shape == (10, 12, 3)
    grey = pf.photometric_stereo(rgb, lights)
    assert grey.albedo.shape == (10, 12)
    np.testing.assert_allclose(grey.normals, ref.normals, atol=1e-5)


def test_lights_are_normalised_and_intensities_divide():
    scene = pf.render("sphere", size=40, n_lights=8, elevation=50.0)
    e = np.linspace(0.5, 2.0, scene.lights.shape[0])
    out = pf.photometric_stereo(scene.images * e[:, None, None], 3.0 * scene.lights, mask=scene.mask,
                                intensities=e, method="threshold")
    assert pf.error_stats(pf.angular_error(out.normals, scene.normals, out.mask))["mean"] < 0.01
    assert abs(np.nanmedian(out.albedo[out.mask]) - 0.8) < 1e-4


def test_unsolvable_pixels_are_nan_and_counted():
    rng = np.random.default_rng(3)
    images, lights = random_problem(rng)
    images[:, 0, 0] = 0.0
    mask = np.ones(images.shape[1:], bool)
    mask[1, 1] = False
    out = pf.photometric_stereo(images, lights, mask=mask)
    assert not out.mask[0, 0] and np.isnan(out.normals[0, 0]).all()
    assert not out.mask[1, 1] and np.isnan(out.albedo[1, 1])
    assert out.pixels_unsolved == 1
    assert out.pixels_solved == mask.sum() - 1


@pytest.mark.parametrize(
    "call, exc, needle",
    [
        (lambda im, l: pf.photometric_stereo(im[0], l), pf.ShapeError, "(n, h, w)"),
        (lambda im, l: pf.photometric_stereo(im[..., None].repeat(2, -1), l), pf.ShapeError, "(n, h, w)"),
        (lambda im, l: pf.photometric_stereo(im.astype(np.int32), l), pf.DTypeError, "int32"),
        (lambda im, l: pf.photometric_stereo(im.astype(np.complex64), l), pf.DTypeError, "complex64"),
        (lambda im, l: pf.photometric_stereo(im, l[:5]), pf.ShapeError, "9 images"),
        (lambda im, l: pf.photometric_stereo(im, l[:, :2]), pf.ShapeError, "(n, 3)"),
        (lambda im, l: pf.photometric_stereo(im, np.where(np.eye(9, 3) > 0, np.nan, l)), pf.LightsError, "non-finite"),
        (lambda im, l: pf.photometric_stereo(im, l * np.array([1.0, 1.0, 0.0])), pf.LightsError, "coplanar"),
        (lambda im, l: pf.photometric_stereo(im[:2], l[:2]), pf.LightsError, "at least 3"),
        (lambda im, l: pf.photometric_stereo(np.zeros((9, 0, 4), np.float32), l), pf.ShapeError, "non-empty"),
        (lambda im, l: pf.photometric_stereo(im, np.zeros((0, 3))), pf.LightsError, "at least 3"),
        (lambda im, l: pf.photometric_stereo(im, l, mask=np.ones((3, 3), bool)), pf.ShapeError, "mask"),
        (lambda im, l: pf.photometric_stereo(im, l, method="magic"), pf.ParameterError, "unknown method"),
        (lambda im, l: pf.photometric_stereo(im, l, intensities=np.zeros(9)), pf.LightsError, "intensity"),
        (lambda im, l: pf.photometric_stereo(im, l, intensities=np.ones(4)), pf.LightsError, "4 intensities"),
        (lambda im, l: pf.integrability(im[0]), pf.ShapeError, "(h, w, 3)"),
        (lambda im, l: pf.integrate((im[0], im[1, :3])), pf.ShapeError, "shape of p"),
        (lambda im, l: pf.integrate(np.full((4, 4, 3), np.nan, np.float32)), pf.PhotoformError, "no valid pixel"),
        (lambda im, l: pf.integrate(im[0][..., None].repeat(3, -1), method="spiral"), pf.ParameterError, "spiral"),
        (lambda im, l: pf.angular_error(np.ones((4, 4, 3)), np.ones((4, 5, 3))), pf.ShapeError, "normals_gt"),
        (lambda im, l: pf.render("cube"), pf.ParameterError, "cube"),
        (lambda im, l: pf.load_dataset("/nonexistent/folder"), FileNotFoundError, "/nonexistent/folder"),
        (lambda im, l: pf.load_dataset(".", layout="weird"), pf.ParameterError, "unknown layout"),
    ],
)
def test_bad_input_raises_the_documented_exception(call, exc, needle):
    rng = np.random.default_rng(0)
    images, lights = random_problem(rng)
    with pytest.raises(exc) as info:
        call(images, lights)
    assert needle in str(info.value)
    assert isinstance(info.value, (pf.PhotoformError, OSError))
    if isinstance(info.value, pf.PhotoformError):
        assert isinstance(info.value, ValueError)


def test_integrability_signs_and_integration():
    # z = 0.3 x - 0.2 y (x right, y up): p = 0.3, q = -0.2 everywhere.
    h, w = 12, 15
    n = np.empty((h, w, 3), np.float32)
    n[...] = np.array([-0.3, 0.2, 1.0]) / np.linalg.norm([-0.3, 0.2, 1.0])
    res = pf.integrability(n)
    np.testing.assert_allclose(res.p, 0.3, atol=1e-6)
    np.testing.assert_allclose(res.q, -0.2, atol=1e-6)
    assert res.outliers == 0 and res.evaluated == h * w
    for method in ("column", "row", "average"):
        z = pf.integrate(n, method=method)
        assert z.shape == (h, w) and z.dtype == np.float32
        np.testing.assert_allclose(np.diff(z, axis=1), 0.3, atol=1e-5)
        np.testing.assert_allclose(np.diff(z, axis=0), 0.2, atol=1e-5)  # rows go down: -dy
        z2 = pf.integrate((res.p, res.q), method=method)
        np.testing.assert_allclose(z, z2, atol=1e-5)


def test_render_gives_back_its_normals():
    s = pf.render("bumps", size=(40, 50), albedo=(0.8, 0.6, 0.4), bits=16)
    assert s.images.shape == (13, 40, 50, 3) and s.images.dtype == np.float32
    assert s.depth.shape == (40, 50) and s.mask.all()
    out = pf.photometric_stereo(s.images, s.lights, method="threshold", colour="per-channel")
    assert pf.error_stats(pf.angular_error(out.normals, s.normals))["mean"] < 0.05
    np.testing.assert_allclose(np.nanmedian(out.albedo.reshape(-1, 3), axis=0), [0.8, 0.6, 0.4], atol=1e-3)


def test_eight_threads_match_sequential_and_release_the_gil():
    rng = np.random.default_rng(11)
    problems = [random_problem(rng, n=24, h=160, w=200) for _ in range(8)]
    sequential = [pf.photometric_stereo(im, l, method="shadow-trick") for im, l in problems]
    results = [None] * 8
    spans = [None] * 8

    def work(i):
        t0 = time.perf_counter()
        results[i] = pf.photometric_stereo(*problems[i], method="shadow-trick")
        spans[i] = (t0, time.perf_counter())

    threads = [threading.Thread(target=work, args=(i,)) for i in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for a, b in zip(results, sequential):
        np.testing.assert_array_equal(a.normals, b.normals)
        np.testing.assert_array_equal(a.albedo, b.albedo)
        np.testing.assert_array_equal(a.residual, b.residual)
    # With the GIL held no two calls could overlap in time.
    overlaps = sum(
        1 for i in range(8) for j in range(i + 1, 8) if spans[i][0] < spans[j][1] and spans[j][0] < spans[i][1]
    )
    assert overlaps > 0


def test_gil_is_released_during_the_solve():
    """With the switch interval far longer than the solve, another Python
    thread can only run during it if the solve released the GIL."""
    rng = np.random.default_rng(12)
    images, lights = random_problem(rng, n=48, h=300, w=300)
    counter = [0]
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            counter[0] += 1

    old = sys.getswitchinterval()
    sys.setswitchinterval(1.0)
    try:
        t = threading.Thread(target=spin)
        t.start()
        before = counter[0]
        pf.photometric_stereo(images, lights, method="threshold")
        after = counter[0]
        stop.set()
        t.join()
    finally:
        sys.setswitchinterval(old)
    assert after > before


def plane_normals(h, w, a, b):
    n = np.empty((h, w, 3), np.float32)
    n[...] = np.array([-a, -b, 1.0]) / np.linalg.norm([-a, -b, 1.0])
    return n


@pytest.mark.parametrize("method", ["masked", "discontinuity"])
def test_mask_aware_integrators_on_an_l_shape(method):
    h, w, a, b = 40, 50, 0.3, -0.2
    n = plane_normals(h, w, a, b)
    mask = np.zeros((h, w), bool)
    mask[20:, :] = True
    mask[:, :15] = True
    z = pf.integrate(n, method=method, mask=mask)
    assert np.isnan(z[~mask]).all()
    yy, xx = np.mgrid[0:h, 0:w]
    truth = a * xx - b * yy  # rows go down: -y
    err = (z - truth)[mask]
    assert np.abs(err - err.mean()).max() < 1e-2
    rect = pf.integrate(n, method="poisson", mask=mask)
    err = (rect - truth)[mask]
    assert np.abs(err - err.mean()).max() > 0.5  # rectangle methods cannot follow the L


def test_perspective_integration_of_a_plane():
    fx, fy, cx, cy = 400.0, 410.0, 30.0, 20.0
    h, w = 40, 60
    m = np.array([0.2, -0.3, -1.0])  # camera-frame plane normal (y down, z forward)
    v, u = np.mgrid[0:h, 0:w]
    rays = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u, float)], -1)
    depth = (m[2] * 100.0) / (rays @ m)
    n = np.empty((h, w, 3), np.float32)
    n[...] = np.array([m[0], -m[1], -m[2]]) / np.linalg.norm(m)
    z = pf.integrate(n, method="masked", intrinsics=(fx, fy, cx, cy))
    ratio = depth / z
    assert np.allclose(ratio, ratio.mean(), rtol=1e-4)
    with pytest.raises(pf.ParameterError, match="needs normals"):
        pf.integrate((n[..., 0], n[..., 1]), method="masked", intrinsics=(fx, fy, cx, cy))
    with pytest.raises(pf.ParameterError):
        pf.integrate(n, intrinsics=(-1.0, fy, cx, cy))


def numpy_trimmed(images, lights, dark=0.2, bright=0.2):
    """Per-pixel rank trimming, vectorised: exact zeros never used; of the
    rest, the darkest and brightest fractions dropped; least squares."""
    n = images.shape[0]
    i = images.reshape(n, -1).astype(np.float64).T  # (p, n)
    order = np.argsort(i, axis=1, kind="stable")
    rank = np.empty_like(order)
    np.put_along_axis(rank, order, np.arange(n)[None, :].repeat(len(i), 0), axis=1)
    zeros = (i <= 0).sum(axis=1)
    m = n - zeros
    lo = np.floor(dark * m).astype(int)
    hi = np.maximum(m - np.floor(bright * m).astype(int), lo)
    keep = np.maximum(hi - lo, np.minimum(m, 3))
    lo = np.minimum(lo, m - keep)
    hi = lo + keep
    r = rank - zeros[:, None]
    wgt = ((r >= lo[:, None]) & (r < hi[:, None])).astype(np.float64)
    a = np.einsum("pk,ki,kj->pij", wgt, lights, lights)
    b = np.einsum("pk,pk,ki->pi", wgt, i, lights)
    g = np.linalg.solve(a, b[..., None])[..., 0]
    return g.reshape(images.shape[1:] + (3,))


@pytest.mark.parametrize("seed", range(4))
def test_trimmed_matches_numpy(seed):
    rng = np.random.default_rng(200 + seed)
    images, lights = random_problem(rng, n=20, h=9, w=8)
    rho, n = split(numpy_trimmed(images, lights))
    out = pf.photometric_stereo(images, lights, method="trimmed")
    np.testing.assert_allclose(out.albedo, rho, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(out.normals, n, atol=1e-4)
    # Other fractions, as keywords.
    rho2, n2 = split(numpy_trimmed(images, lights, 0.1, 0.3))
    out2 = pf.photometric_stereo(images, lights, method="trimmed", trim_dark=0.1, trim_bright=0.3)
    np.testing.assert_allclose(out2.normals, n2, atol=1e-4)


def test_robust_methods_beat_least_squares_on_a_shiny_scene():
    scene = pf.render("bumps", size=64, n_lights=24, elevation=35.0, cast_shadows=True,
                      specular=1.0, shininess=80.0, bits=16)
    def err(method):
        out = pf.photometric_stereo(scene.images, scene.lights, mask=scene.mask, method=method)
        return pf.error_stats(pf.angular_error(out.normals, scene.normals, scene.mask))["mean"]
    ls = err("least-squares")
    for m in ["trimmed", "cauchy", "l1", "huber", "tukey", "low-rank", "lobes"]:
        # low-rank wants more lights than 25: a smaller margin.
        assert err(m) < (0.75 if m == "low-rank" else 0.6) * ls, m


def test_robust_parameters_raise_the_documented_error():
    images, lights = random_problem(np.random.default_rng(1))
    for kw, needle in [({"trim_dark": 0.7, "trim_bright": 0.4}, "trim_bright"),
                       ({"trim_dark": -0.1}, "trim_dark"),
                       ({"cauchy_c": 0.0}, "cauchy_c"),
                       ({"huber_k": -1.0}, "huber_k"),
                       ({"tukey_c": float("nan")}, "tukey_c"),
                       ({"clip": -1.0}, "clip"),
                       ({"lobe_spread": 3.0}, "lobe_spread"),
                       ({"lobe_propagate": 17}, "lobe_propagate"),
                       ({"lobe_profile": 9}, "lobe_profile"),
                       ({"lobe_bright": 1.0}, "lobe_bright")]:
        with pytest.raises(pf.ParameterError, match=needle):
            pf.photometric_stereo(images, lights, method="cauchy", **kw)
    with pytest.raises(pf.ParameterError, match="max_iterations"):
        pf.photometric_stereo(images, lights, method="l1", max_iterations=-1)
    with pytest.raises(TypeError):
        pf.photometric_stereo(images, lights, method="l1", max_iterations=2.5)
    with pytest.raises(pf.ParameterError, match="lobes"):
        pf.photometric_stereo(images, lights, method="lobe")


def test_lobes_profile_is_a_keyword_and_changes_the_answer():
    scene = pf.render("sphere", size=40, n_lights=20, elevation=45.0)
    # A diffuse falloff shared by every pixel: i = ρ s (0.6 + 0.4 s).
    s = np.clip(np.einsum("hwc,kc->khw", np.nan_to_num(scene.normals), scene.lights), 0, None)
    images = (scene.images * (0.6 + 0.4 * s)).astype(np.float32)
    err = {}
    for p in (0, 2):
        out = pf.photometric_stereo(images, scene.lights, mask=scene.mask, method="lobes", lobe_profile=p)
        err[p] = pf.error_stats(pf.angular_error(out.normals, scene.normals, scene.mask))["mean"]
        if p == 0:
            assert out.diffuse_profile is None
        else:
            h = out.diffuse_profile
            assert len(h) == 9 and h[-1] == 1.0 and h[0] < 0.97 and h[0] < h[4], h  # 0.94 when written
    assert err[2] < 0.75 * err[0], err  # 1.54 against 2.34 when written


def test_reject_images_drops_lights_behind_and_unlit_images():
    scene = pf.render("sphere", size=32, n_lights=8, elevation=45.0, bits=16)
    images = np.concatenate([scene.images, scene.images[:2]], axis=0)
    lights = np.concatenate([scene.lights, [[0.0, 0.0, -1.0], [0.6, 0.0, 0.8]]], axis=0)
    n = len(scene.lights)
    images[n + 1] = 0.0  # a light that reached nothing
    kept, dropped = pf.reject_images(images, lights, mask=scene.mask)
    assert kept == list(range(n))
    assert [i for i, _ in dropped] == [n, n + 1]
    assert "behind" in dropped[0][1] or "z" in dropped[0][1]
    assert "lit" in dropped[1][1]
    out = pf.photometric_stereo(images[kept], lights[kept], mask=scene.mask)
    clean = pf.photometric_stereo(scene.images, scene.lights, mask=scene.mask)
    np.testing.assert_array_equal(out.normals, clean.normals)
    # Options are checked; too few images left is an error, not an empty solve.
    with pytest.raises(pf.ParameterError, match="min_lit_fraction"):
        pf.reject_images(images, lights, min_lit_fraction=2.0)
    with pytest.raises(pf.ShapeError):
        pf.reject_images(images[:4], lights[:4], min_lit_fraction=1.0)


def test_ps_task_with_max_memory_solves_in_bands_with_the_in_memory_bits(cli, tmp_path):
    # A stack larger than the budget from Python: the CLI's `ps` as a call,
    # staged in a file band by band; the normals equal the in-memory run's.
    data = tmp_path / "big"
    subprocess.run([str(cli), "render", "--shape", "bumps", "--size", "400x300", "--lights", "60",
                    "--bits", "16", "-q", "-o", str(data)], check=True)
    runs = {}
    for name, extra in [("memory", []), ("bands", ["--max-memory", "12M"])]:
        out = tmp_path / name
        summary = json.loads(pf.ps_task(["ps", str(data), "-o", str(out), "-q", "--mask", "none",
                                         "--outputs", "normals-exr,albedo", *extra]))
        runs[name] = (summary, out / "big")
    note = runs["bands"][0].get("note") or ""
    assert "bands" in note and "staged" in note, runs["bands"][0]
    assert "bands" not in (runs["memory"][0].get("note") or "")
    for f in ["normals.exr", "albedo.png"]:
        assert (runs["memory"][1] / f).read_bytes() == (runs["bands"][1] / f).read_bytes(), f
    assert runs["memory"][0]["pixels_solved"] == runs["bands"][0]["pixels_solved"] == 400 * 300
    # A budget below what the outputs need is refused with the figure.
    with pytest.raises(pf.PhotoformError, match="too small"):
        pf.ps_task(["ps", str(data), "-o", str(tmp_path / "tiny"), "-q", "--max-memory", "1M"])
    assert not (tmp_path / "tiny" / "big").exists()
    # The command's message, each cause once.
    with pytest.raises(pf.PhotoformError) as e:
        pf.ps_task(["ps", str(tmp_path / "nope"), "-o", str(tmp_path / "o2"), "-q"])
    assert str(e.value) == f"{tmp_path / 'nope'}: no such folder"


def test_integer_masks_are_non_zero_inside():
    scene = pf.render("sphere", size=(24, 30), n_lights=8)
    want = pf.photometric_stereo(scene.images, scene.lights, mask=scene.mask)
    for dtype in (np.int64, np.int32, np.int8, np.uint32, np.float16, ">u2", ">f4"):
        got = pf.photometric_stereo(scene.images, scene.lights, mask=scene.mask.astype(dtype) * 3)
        np.testing.assert_array_equal(got.mask, want.mask)
        np.testing.assert_array_equal(got.normals, want.normals)
    assert pf.integrability(want.normals, mask=scene.mask.astype(np.int64)).evaluated == \
        pf.integrability(want.normals, mask=scene.mask).evaluated
    with pytest.raises(pf.DTypeError, match="bool, uint8"):
        pf.photometric_stereo(scene.images, scene.lights, mask=np.full((24, 30), "x"))
