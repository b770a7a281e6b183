"""Colour constancy against a numpy/scipy implementation of the same formulas,
known answers, the exercise image, bad input."""

import math

import numpy as np
import pytest
import scipy.ndimage as ndi

import photoform as pf


# ---- a straightforward numpy implementation of e^{n,p,sigma} ---------------

def kernel(sigma, order):
    if sigma == 0:
        return {0: np.array([0.0, 1.0, 0.0]), 1: np.array([-0.5, 0.0, 0.5]), 2: np.array([1.0, -2.0, 1.0])}[order]
    r = math.ceil(3 * sigma)
    x = np.arange(-r, r + 1, dtype=float)
    g = np.exp(-x * x / (2 * sigma * sigma))
    g /= g.sum()
    if order == 0:
        return g
    if order == 1:
        k = -x / sigma**2 * g
        return k / (x * k).sum()
    k = (x * x - sigma**2) / sigma**4 * g
    k -= k.mean()
    return k / ((x * x * k).sum() / 2)


def filt(f, kx, ky):
    return ndi.correlate1d(ndi.correlate1d(f, kx, axis=1, mode="reflect"), ky, axis=0, mode="reflect")


def numpy_estimate(img, n, p, sigma, saturation=0.95, black=0.0):
    img = img.astype(np.float64)
    m = img.max(axis=2)
    valid = (m < saturation) & (m > black)
    if n > 0 or sigma > 0:
        r = (math.ceil(3 * sigma) if sigma > 0 else 1) + n
        valid = ndi.binary_erosion(valid, structure=np.ones((2 * r + 1, 2 * r + 1)), border_value=1)
    e = np.zeros(3)
    for c in range(3):
        f = img[..., c]
        if n == 0 and sigma == 0:
            resp = np.abs(f)
        elif n == 0:
            k0 = kernel(sigma, 0)
            resp = np.abs(filt(f, k0, k0))
        elif n == 1:
            k0, k1 = kernel(sigma, 0), kernel(sigma, 1)
            resp = np.hypot(filt(f, k1, k0), filt(f, k0, k1))
        else:
            k0, k1, k2 = kernel(sigma, 0), kernel(sigma, 1), kernel(sigma, 2)
            fxx, fyy, fxy = filt(f, k2, k0), filt(f, k0, k2), filt(f, k1, k1)
            resp = np.sqrt(fxx**2 + fyy**2 + 2 * fxy**2)
        v = resp[valid]
        e[c] = v.max() if math.isinf(p) else np.mean(v**p) ** (1 / p)
    return e / np.linalg.norm(e)


def angle(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return math.degrees(math.acos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))


def numpy_stats(errors):
    v = np.sort(np.asarray(errors))
    k = max(1, int(round(len(v) / 4)))
    q1, q2, q3 = np.percentile(v, [25, 50, 75])
    return {"mean": v.mean(), "median": q2, "trimean": (q1 + 2 * q2 + q3) / 4, "best25": v[:k].mean(),
            "worst25": v[-k:].mean(), "max": v[-1]}


METHODS = [
    ("grey-world", {}, (0, 1, 0)),
    ("white-patch", {}, (0, math.inf, 0)),
    ("shades-of-grey", {"p": 6}, (0, 6, 0)),
    ("general-grey-world", {"p": 6, "sigma": 2}, (0, 6, 2)),
    ("grey-edge-1", {"p": 6, "sigma": 2}, (1, 6, 2)),
    ("grey-edge-2", {"p": 6, "sigma": 2}, (2, 6, 2)),
    ("grey-edge-1", {"p": 1, "sigma": 1}, (1, 1, 1)),
]


def cc2018(data):
    root = data / "cc2018-dev"
    names = sorted(p.name for p in (root / "data").glob("*.npy"))
    return [(n, np.load(root / "data" / n), np.load(root / "labels" / n)) for n in names]


def test_cc2018_statistics_equal_numpy(data):
    items = cc2018(data)
    assert len(items) == 86
    for name, params, (n, p, sigma) in METHODS:
        ours = [pf.estimate_illuminant(img, name, **params) for _, img, _ in items]
        ref = [numpy_estimate(img, n, p, sigma) for _, img, _ in items]
        per_image = [angle(a, b) for a, b in zip(ours, ref)]
        assert max(per_image) < 0.01, (name, params, max(per_image))
        e_ours = [angle(o, t) for o, (_, _, t) in zip(ours, items)]
        e_ref = [angle(r, t) for r, (_, _, t) in zip(ref, items)]
        s_ours, s_ref = numpy_stats(e_ours), numpy_stats(e_ref)
        for k in s_ref:
            assert abs(s_ours[k] - s_ref[k]) < 0.01, (name, k, s_ours[k], s_ref[k])
    # The library's own evaluation gives the same table.
    table = pf.evaluate(data / "cc2018-dev", [(m, p) for m, p, _ in METHODS])
    assert len(table) == len(METHODS)
    gw = table["grey-world"]
    sog = table["shades-of-grey(p=6)"]
    assert sog["mean"] < gw["mean"] and sog["median"] < gw["median"]
    e_gw = [angle(pf.estimate_illuminant(img), t) for _, img, t in items]
    assert abs(numpy_stats(e_gw)["trimean"] - gw["trimean"]) < 1e-9


def test_known_light_within_a_tenth_of_a_degree():
    rng = np.random.default_rng(0)
    refl = rng.random((128, 160, 3))
    refl *= 0.5 / refl.mean(axis=(0, 1))  # a grey world: channel means equal
    light = np.array([0.8, 0.55, 0.3])
    img = (refl * light).astype(np.float32)
    e = pf.estimate_illuminant(img, saturation=2.0)
    assert angle(e, light) < 0.1
    assert abs(np.linalg.norm(e) - 1) < 1e-12


def test_white_patch_finds_its_colour():
    img = np.full((40, 50, 3), 0.05, np.float32)
    img[10:14, 20:25] = [0.7, 0.8, 0.6]
    assert angle(pf.estimate_illuminant(img, "white-patch"), [0.7, 0.8, 0.6]) < 1e-4


def test_grey_image_is_neutral_and_unusable_images_fail():
    grey = np.repeat(np.random.default_rng(1).random((30, 30, 1)) * 0.8, 3, axis=2)
    for name, params, _ in METHODS:
        assert angle(pf.estimate_illuminant(grey, name, **params), [1, 1, 1]) < 1e-3
    with pytest.raises(pf.PhotoformError, match="no usable pixel"):
        pf.estimate_illuminant(np.zeros((8, 8, 3), np.uint8))
    with pytest.raises(pf.PhotoformError, match="no usable pixel"):
        pf.estimate_illuminant(np.full((8, 8, 3), 255, np.uint8), "shades-of-grey")
    with pytest.raises(pf.ShapeError):
        pf.estimate_illuminant(np.zeros((8, 8), np.float32))
    with pytest.raises(pf.ParameterError, match="unknown constancy method"):
        pf.estimate_illuminant(grey, "magic")
    with pytest.raises(pf.ParameterError):
        pf.estimate_illuminant(grey, "shades-of-grey", p=0.5)
    with pytest.raises(pf.ParameterError, match="required"):
        pf.correct(grey)


def test_awb_exercise_correction(data):
    import cv2

    img = cv2.imread(str(data / "cv1" / "color_constancy" / "awb.jpg"))[..., ::-1].copy()
    assert img.shape == (320, 256, 3)  # 256 wide, 320 high
    out = pf.correct(img, form="exercise")
    assert out.dtype == np.float32
    means = out.reshape(-1, 3).mean(axis=0) * 255
    np.testing.assert_allclose(means, 128.0, atol=0.01)
    assert out.max() > 1.0  # not clipped
    clipped = pf.correct(img, form="exercise", dtype="uint8")
    assert clipped.dtype == np.uint8
    cmeans = clipped.reshape(-1, 3).mean(axis=0)
    print("awb exercise correction, clipped 8-bit channel means:", cmeans)
    assert (cmeans < 128).all() and (cmeans > 120).all()
    # uint8 fast path equals the float path.
    e8 = pf.estimate_illuminant(img)
    ef = pf.estimate_illuminant(img.astype(np.float32) / 255)
    assert angle(e8, ef) < 1e-4
    neutral = pf.correct(img, e8, dtype="uint8")
    ref = np.clip(np.round(img * pf.correct(np.ones((1, 1, 3), np.float32), e8)[0, 0]), 0, 255)
    assert np.abs(neutral.astype(int) - ref).max() <= 1


# ---- learned (FFCC) and grey pixels ----------------------------------------

def test_ffcc_builtin_equals_the_cli_and_reports_confidence(data, cli, tmp_path):
    import json
    import subprocess

    files = sorted((data / "cc2018-5d" / "data").glob("*.npy"))[:5]
    out = tmp_path / "e.json"
    subprocess.run([str(cli), "constancy", "estimate", *map(str, files), "--method", "ffcc",
                    "--json", str(out), "-q"], check=True)
    rows = json.loads(out.read_text())["estimates"]
    for f, row in zip(files, rows):
        img = np.load(f)
        e = pf.estimate_illuminant(img, "ffcc")
        assert angle(e, row["illuminant"]) < 1e-6
        d = pf.ffcc_estimate(img)
        assert angle(d["illuminant"], e) < 1e-12
        assert d["uncertainty"] == pytest.approx(row["uncertainty"], abs=1e-9)
        cov = np.array(d["covariance"])
        assert cov.shape == (2, 2) and np.all(np.linalg.eigvalsh(cov) > 0)
        # log-chroma and illuminant agree: u = ln(g/r), v = ln(g/b).
        u, v = d["log_chroma"]
        assert u == pytest.approx(math.log(e[1] / e[0]), abs=1e-9)
        assert v == pytest.approx(math.log(e[1] / e[2]), abs=1e-9)
    # float64, uint16 inputs are accepted and agree with float32.
    img = np.load(files[0])
    a = pf.estimate_illuminant(img.astype(np.float64), "ffcc")
    b = pf.estimate_illuminant(np.round(img * 65535).astype(np.uint16), "ffcc")
    assert angle(a, rows[0]["illuminant"]) < 1e-6 and angle(b, a) < 0.05


def test_ffcc_in_evaluate_and_with_a_model_file(data, cli, tmp_path):
    import subprocess

    table = pf.evaluate(data / "cc2018-dev", ["shades-of-grey", "ffcc"])
    assert set(table) == {"shades-of-grey(p=6)", "ffcc(built-in)"}
    # The built-in model saw these images in training: far better than SoG.
    assert table["ffcc(built-in)"]["mean"] < 0.8 * table["shades-of-grey(p=6)"]["mean"]
    model = tmp_path / "dev.pfcc"
    subprocess.run([str(cli), "constancy", "train", str(data / "cc2018-dev"), "-o", str(model),
                    "--bins", "32", "--bin-size", "0.0625", "-q"], check=True)
    t = pf.evaluate(data / "cc2018-dev", ["ffcc"], model=model)
    assert list(t) == ["ffcc(dev.pfcc)"] and t["ffcc(dev.pfcc)"]["count"] == 86
    img = np.load(sorted((data / "cc2018-dev" / "data").glob("*.npy"))[0])
    assert pf.estimate_illuminant(img, "ffcc", model=str(model)).shape == (3,)
    bad = tmp_path / "bad.pfcc"
    bad.write_bytes(b"not a model at all")
    with pytest.raises(pf.PhotoformError, match="not a photoform FFCC model"):
        pf.estimate_illuminant(img, "ffcc", model=bad)
    with pytest.raises(pf.ParameterError, match="model"):
        pf.estimate_illuminant(img, "grey-world", model=model)
    # evaluate: a tuple of names and an ("ffcc", {}) pair as a list does;
    # a dict (its parameters would be dropped), a model without ffcc and
    # options out of their domain are refused before any image is read.
    t = pf.evaluate(data / "cc2018-dev", ("grey-world", ("ffcc", {})))
    assert set(t) == {"grey-world", "ffcc(built-in)"}
    with pytest.raises(pf.ParameterError, match="not a dict"):
        pf.evaluate(data / "cc2018-dev", {"shades-of-grey": {"p": 2}})
    with pytest.raises(pf.ParameterError, match="model"):
        pf.evaluate(data / "cc2018-dev", "grey-world", model=model)
    with pytest.raises(pf.ParameterError, match="saturation"):
        pf.evaluate(tmp_path / "no-such-folder", "grey-world", saturation=0.0)
    with pytest.raises(Exception, match="no such|not found|No such"):
        pf.ffcc_estimate(img, tmp_path / "missing.pfcc")


def test_grey_pixel_finds_the_grey_surface():
    rng = np.random.default_rng(3)
    light = np.array([0.8, 0.55, 0.3])
    # Left: a grey surface whose lightness varies; right: a coloured one
    # whose chroma varies too (each channel its own texture).
    tex = 0.3 + 0.6 * rng.random((48, 48, 1))
    coloured = [0.1, 0.9, 0.2] * (0.3 + 0.7 * rng.random((48, 48, 3)))
    refl = np.where(np.arange(48)[None, :, None] < 24, 0.5 * tex, coloured)
    img = (refl * light).astype(np.float32)
    e = pf.estimate_illuminant(img, "grey-pixel", percentile=5)
    assert angle(e, light) < 1.0
    assert angle(pf.estimate_illuminant(img), light) > 5
    with pytest.raises(pf.ParameterError, match="percent"):
        pf.estimate_illuminant(img, "grey-pixel", percentile=0)
