"""Colour spaces against OpenCV and scikit-image (test-only oracles) and the
formulas, round trips and edge cases.

Tolerances: 8-bit results within 1 level (hue on the circle); float results
within 1e-5 of the channel's range (hue compared in turns on the circle,
L* per 100, a*/b* per 100)."""

import math

import cv2
import numpy as np
import pytest
import skimage.color as skc

import photoform as pf


@pytest.fixture(scope="module")
def images(request):
    from conftest import data_dir

    rng = np.random.default_rng(7)
    rnd = rng.integers(0, 256, (64, 80, 3), dtype=np.uint8)
    rnd[0, :6] = [[0, 0, 0], [255, 255, 255], [128, 128, 128], [255, 0, 0], [0, 255, 0], [0, 0, 255]]
    peppers = cv2.imread(str(data_dir() / "cv1" / "colorspace" / "peppers.png"))[..., ::-1].copy()
    assert peppers.shape == (384, 512, 3)
    return {"random": rnd, "peppers": peppers}


def hue_diff(a, b, period):
    d = np.abs(a.astype(np.float64) - b.astype(np.float64)) % period
    return np.minimum(d, period - d)


def check8(ours, ref, hue_period=None):
    assert ours.dtype == ref.dtype == np.uint8, (ours.dtype, ref.dtype)
    d = np.abs(ours.astype(int) - ref.astype(int))
    if hue_period:
        d[..., 0] = hue_diff(ours[..., 0], ref[..., 0], hue_period)
    assert d.max() <= 1, d.reshape(-1, d.shape[-1]).max(axis=0)


def checkf(ours, ref, ranges, hue=None, tol=1e-5):
    assert ours.shape == ref.shape
    d = np.abs(ours.astype(np.float64) - ref.astype(np.float64))
    if hue is not None:
        d[..., 0] = hue_diff(ours[..., 0], ref[..., 0], hue)
    rel = d / np.asarray(ranges, float)
    assert rel.max() <= tol, rel.reshape(-1, rel.shape[-1]).max(axis=0)


@pytest.mark.parametrize("name", ["random", "peppers"])
def test_opencv_8bit(images, name):
    img = images[name]
    bgr = np.ascontiguousarray(img[..., ::-1])
    check8(pf.convert(img, "hsv", preset="opencv"), cv2.cvtColor(img, cv2.COLOR_RGB2HSV), 180)
    check8(pf.convert(bgr, "hsv", source="bgr", preset="opencv"), cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV), 180)
    check8(pf.convert(img, "hsl", preset="opencv"), cv2.cvtColor(img, cv2.COLOR_RGB2HLS), 180)
    check8(pf.convert(img, "ycbcr", preset="opencv"), cv2.cvtColor(img, cv2.COLOR_RGB2YCrCb))
    check8(pf.convert(bgr, "ycbcr", source="bgr", preset="opencv"), cv2.cvtColor(bgr, cv2.COLOR_BGR2YCrCb))
    g = pf.convert(img, "grey", preset="opencv")
    assert g.dtype == np.uint8 and np.abs(g.astype(int) - cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)).max() <= 1
    # OpenCV's 8-bit Lab runs through fixed-point tables: up to 3 levels from the exact value on peppers (2 on random; < 0.1 % of pixels above 1).
    lab = pf.convert(img, "lab", preset="opencv", encoding="srgb")
    assert lab.dtype == np.uint8
    assert np.abs(lab.astype(int) - cv2.cvtColor(img, cv2.COLOR_RGB2Lab).astype(int)).max() <= 3
    # Inverses on OpenCV's own representations.
    hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)
    back = pf.convert(hsv, "rgb", source="hsv", preset="opencv")
    assert np.abs(back.astype(int) - cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB).astype(int)).max() <= 1
    ycc = cv2.cvtColor(img, cv2.COLOR_RGB2YCrCb)
    back = pf.convert(ycc, "rgb", source="ycbcr", preset="opencv")
    assert np.abs(back.astype(int) - cv2.cvtColor(ycc, cv2.COLOR_YCrCb2RGB).astype(int)).max() <= 1
    hls = cv2.cvtColor(img, cv2.COLOR_RGB2HLS)
    check8(pf.convert(hls, "rgb", source="hsl", preset="opencv"), cv2.cvtColor(hls, cv2.COLOR_HLS2RGB))
    # OpenCV's 8-bit Lab (L 255/100, a and b + 128) back to sRGB; photoform's
    # contiguous and strided (reversed columns) views both within a level.
    lab = cv2.cvtColor(img, cv2.COLOR_RGB2Lab)
    check8(pf.convert(lab, "rgb", source="lab", preset="opencv"), cv2.cvtColor(lab, cv2.COLOR_Lab2RGB))
    check8(pf.convert(lab[:, ::-1], "rgb", source="lab", preset="opencv"),
           cv2.cvtColor(np.ascontiguousarray(lab[:, ::-1]), cv2.COLOR_Lab2RGB))


@pytest.mark.parametrize("name", ["random", "peppers"])
def test_opencv_float(images, name):
    f = images[name].astype(np.float32) / 255
    checkf(pf.convert(f, "hsv", preset="opencv"), cv2.cvtColor(f, cv2.COLOR_RGB2HSV), [360, 1, 1], hue=360)
    # OpenCV forms 2 - (max + min) in float32 for light pixels and so returns
    # S = 1.0000153 for (254, 254, 255); ours is the exact 1 (float64 check below).
    checkf(pf.convert(f, "hsl", preset="opencv"), cv2.cvtColor(f, cv2.COLOR_RGB2HLS), [360, 1, 1], hue=360, tol=2e-5)
    checkf(pf.convert(f, "ycbcr", preset="opencv"), cv2.cvtColor(f, cv2.COLOR_RGB2YCrCb), [1, 1, 1])
    checkf(pf.convert(f, "xyz", preset="opencv"), cv2.cvtColor(f, cv2.COLOR_RGB2XYZ), [1, 1, 1])
    # OpenCV's float Lab takes the cube root from a 1024-node spline table, which
    # rounds the kink at 0.008856: up to 1.6e-3 of 100 there (exact vs skimage below).
    lab_cv = cv2.cvtColor(f, cv2.COLOR_LRGB2Lab)
    checkf(pf.convert(f, "lab", preset="opencv", encoding="linear"), lab_cv, [100, 100, 100], tol=2e-5)
    hsv = cv2.cvtColor(f, cv2.COLOR_RGB2HSV)
    checkf(pf.convert(hsv, "rgb", source="hsv", preset="opencv"), cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB), [1, 1, 1])
    hls = cv2.cvtColor(f, cv2.COLOR_RGB2HLS)
    checkf(pf.convert(hls, "rgb", source="hsl", preset="opencv"), cv2.cvtColor(hls, cv2.COLOR_HLS2RGB), [1, 1, 1])
    xyz = cv2.cvtColor(f, cv2.COLOR_RGB2XYZ)
    checkf(pf.convert(xyz, "rgb", source="xyz", preset="opencv"), cv2.cvtColor(xyz, cv2.COLOR_XYZ2RGB), [1, 1, 1])
    # OpenCV's float inverses of Y'CrCb and Lab use rounded coefficients and
    # its own sRGB curve: 2.7e-4 and 6.2e-4 seen (exact vs scikit-image below).
    ycc = cv2.cvtColor(f, cv2.COLOR_RGB2YCrCb)
    back = pf.convert(ycc, "rgb", source="ycbcr", preset="opencv")
    checkf(back, cv2.cvtColor(ycc, cv2.COLOR_YCrCb2RGB), [1, 1, 1], tol=5e-4)
    lab = cv2.cvtColor(f, cv2.COLOR_RGB2Lab)
    checkf(pf.convert(lab, "rgb", source="lab", preset="opencv"), cv2.cvtColor(lab, cv2.COLOR_Lab2RGB), [1, 1, 1], tol=1e-3)


@pytest.mark.parametrize("name", ["random", "peppers"])
def test_skimage(images, name):
    img = images[name]
    f = img.astype(np.float32) / 255
    checkf(pf.convert(f, "hsv", preset="skimage"), skc.rgb2hsv(f), [1, 1, 1], hue=1)
    checkf(pf.convert(img, "hsv", preset="skimage"), skc.rgb2hsv(img), [1, 1, 1], hue=1)
    checkf(pf.convert(f, "ycbcr", preset="skimage"), skc.rgb2ycbcr(f), [255, 255, 255])
    checkf(pf.convert(img, "ycbcr", preset="skimage"), skc.rgb2ycbcr(img), [255, 255, 255])
    checkf(pf.convert(f, "xyz", preset="skimage"), skc.rgb2xyz(f), [1, 1, 1])
    checkf(pf.convert(f, "lab", preset="skimage"), skc.rgb2lab(f), [100, 100, 100])
    ycc = skc.rgb2ycbcr(f).astype(np.float32)
    checkf(pf.convert(ycc, "rgb", source="ycbcr", preset="skimage"), skc.ycbcr2rgb(ycc), [1, 1, 1])
    hsv = skc.rgb2hsv(f).astype(np.float32)
    checkf(pf.convert(hsv, "rgb", source="hsv", preset="skimage"), skc.hsv2rgb(hsv), [1, 1, 1])
    lab = skc.rgb2lab(f).astype(np.float32)
    checkf(pf.convert(lab, "rgb", source="lab", preset="skimage"), skc.lab2rgb(lab), [1, 1, 1])
    xyz = skc.rgb2xyz(f).astype(np.float32)
    checkf(pf.convert(xyz, "rgb", source="xyz", preset="skimage"), skc.xyz2rgb(xyz), [1, 1, 1])
    # The same through a strided view (its contiguous copy on the fast path).
    checkf(pf.convert(lab[::-1, ::2], "rgb", source="lab", preset="skimage"),
           skc.lab2rgb(lab[::-1, ::2]), [1, 1, 1])


def test_formulas_against_numpy(images):
    f = images["peppers"].astype(np.float32) / 255
    r, g, b = f[..., 0].astype(np.float64), f[..., 1].astype(np.float64), f[..., 2].astype(np.float64)
    opp = np.stack([(r - g) / math.sqrt(2), (r + g - 2 * b) / math.sqrt(6), (r + g + b) / math.sqrt(3)], -1)
    np.testing.assert_allclose(pf.convert(f, "opponent"), opp, atol=2e-6)
    s = r + g + b
    with np.errstate(invalid="ignore", divide="ignore"):
        nrgb = np.where(s[..., None] > 0, np.stack([r, g, b], -1) / s[..., None], 1 / 3)
    np.testing.assert_allclose(pf.convert(f, "normalised-rgb"), nrgb, atol=2e-6)
    greys = {
        "grey-lightness": (np.maximum(np.maximum(r, g), b) + np.minimum(np.minimum(r, g), b)) / 2,
        "grey-average": (r + g + b) / 3,
        "grey-luminosity": 0.21 * r + 0.72 * g + 0.07 * b,
        "grey": 0.299 * r + 0.587 * g + 0.114 * b,
        "grey-bt709": 0.2126 * r + 0.7152 * g + 0.0722 * b,
    }
    for name, want in greys.items():
        got = pf.convert(f, name)
        assert got.shape == f.shape[:2]
        np.testing.assert_allclose(got, want, atol=2e-6)
        got8 = pf.convert(images["peppers"], name)
        assert got8.dtype == np.uint8 and np.abs(got8.astype(float) - np.round(want * 255)).max() <= 1
    # JPEG full-range Y'CbCr with the exact BT.601 constants (the default).
    y = 0.299 * r + 0.587 * g + 0.114 * b
    ycc = np.stack([y, 0.5 + (b - y) / (2 * (1 - 0.114)), 0.5 + (r - y) / (2 * (1 - 0.299))], -1)
    np.testing.assert_allclose(pf.convert(f, "ycbcr"), ycc, atol=2e-6)
    y7 = 0.2126 * r + 0.7152 * g + 0.0722 * b
    s7 = np.stack([16 + 219 * y7, 128 + 224 * (b - y7) / (2 * (1 - 0.0722)), 128 + 224 * (r - y7) / (2 * (1 - 0.2126))], -1) / 255
    np.testing.assert_allclose(pf.convert(f, "ycbcr", standard="709", range="studio"), s7, atol=2e-6)


SPACES = ["hsv", "hsl", "ycbcr", "ycbcr-709", "opponent", "linear", "srgb", "xyz", "lab"]


@pytest.mark.parametrize("preset", ["default", "opencv", "skimage"])
def test_float_round_trips(images, preset):
    f = images["random"].astype(np.float32) / 255
    for space in SPACES:
        back = pf.convert(pf.convert(f, space, preset=preset), "rgb", source=space, preset=preset)
        assert np.abs(back - f).max() < 1e-5, (space, preset, np.abs(back - f).max())


def test_8bit_round_trips(images):
    errors = {}
    for space in ["hsv", "hsl", "ycbcr"]:
        for preset in ["default", "opencv"]:
            img = images["random"]
            back = pf.convert(pf.convert(img, space, preset=preset), "rgb", source=space, preset=preset)
            errors[(space, preset)] = int(np.abs(back.astype(int) - img.astype(int)).max())
    ref = cv2.cvtColor(cv2.cvtColor(images["random"], cv2.COLOR_RGB2HSV), cv2.COLOR_HSV2RGB)
    errors[("hsv", "OpenCV itself")] = int(np.abs(ref.astype(int) - images["random"].astype(int)).max())
    print("8-bit round trip max error:", errors)
    assert errors[("hsv", "default")] <= errors[("hsv", "OpenCV itself")]
    assert errors[("ycbcr", "default")] <= 2


def test_integer_lab_needs_its_integer_form():
    # OpenCV's 8-bit L*a*b* goes back; other integer L*a*b* has no integer
    # form (L runs to 100, a and b are signed): refused, not read as v / 255.
    lab8 = np.array([[[255, 128, 128]]], np.uint8)
    assert pf.convert(lab8, "rgb", source="lab", preset="opencv").tolist() == [[[255, 255, 255]]]
    for x, preset in [(lab8, "default"), (lab8, "skimage"), (lab8.astype(np.uint16) * 257, "opencv")]:
        with pytest.raises(pf.DTypeError, match="has no integer form"):
            pf.convert(x, "rgb", source="lab", preset=preset)
    # Spaces whose float form lies in [0, 1] read integers as v / top.
    lin = np.array([[[0, 128, 255]]], np.uint8)
    back = pf.convert(lin, "rgb", source="linear")
    want = pf.convert(lin.astype(np.float32) / 255, "rgb", source="linear")
    assert back.dtype == np.uint8 and np.abs(back.astype(float) - np.round(want * 255)).max() == 0


def test_edge_cases():
    special = np.array([[[0, 0, 0], [1, 1, 1], [0.5, 0.5, 0.5], [-0.5, 0.2, 1.5], [2.0, -1.0, 0.0]]], np.float32)
    for space in SPACES + ["normalised-rgb", "grey", "grey-lightness"]:
        out = pf.convert(special, space)
        assert np.isfinite(out).all(), space
    hsv = pf.convert(special, "hsv")
    assert hsv[0, 0].tolist() == [0, 0, 0]  # black: hue 0, saturation 0
    assert hsv[0, 1].tolist() == [0, 0, 1]  # white
    assert hsv[0, 2, 0] == 0 and hsv[0, 2, 1] == 0  # grey: hue undefined, 0
    assert pf.convert(special, "normalised-rgb")[0, 0].tolist() == pytest.approx([1 / 3] * 3)
    one = np.array([[[10, 200, 30]]], np.uint8)
    assert pf.convert(one, "hsv").shape == (1, 1, 3)
    empty = np.zeros((0, 4, 3), np.uint8)
    assert pf.convert(empty, "hsv").shape == (0, 4, 3)
    assert pf.convert(np.zeros((3, 0, 3), np.float32), "lab").shape == (3, 0, 3)
    # 16-bit keeps 16 bits: hue over 0..65535, S and V over 65535.
    img16 = (np.random.default_rng(3).random((8, 8, 3)) * 65535).astype(np.uint16)
    h16 = pf.convert(img16, "hsv")
    assert h16.dtype == np.uint16
    ref = pf.convert(img16.astype(np.float32) / 65535, "hsv")
    assert np.abs(h16[..., 2].astype(float) / 65535 - ref[..., 2]).max() < 1e-4
    assert hue_diff(h16[..., 0] / 65536 * 360, ref[..., 0], 360).max() < 0.01
    back = pf.convert(h16, "rgb", source="hsv")
    assert back.dtype == np.uint16 and np.abs(back.astype(int) - img16.astype(int)).max() <= 4
    with pytest.raises(pf.ParameterError, match="unknown colour space"):
        pf.convert(one, "cmyk")
    with pytest.raises(pf.ParameterError, match="no inverse"):
        pf.convert(one, "rgb", source="grey")
    with pytest.raises(pf.ShapeError):
        pf.convert(np.zeros((4, 4), np.uint8), "hsv")
    with pytest.raises(pf.ParameterError, match="preset"):
        pf.convert(one, "hsv", preset="matlab")
    assert pf.convert(one, "bgr").tolist() == [[[30, 200, 10]]]


@pytest.mark.parametrize("dtype", [np.uint8, np.float32])
@pytest.mark.parametrize("to", ["hsv", "hsl", "ycbcr", "lab", "grey", "opponent"])
def test_out_equals_the_returned_array(to, dtype):
    rng = np.random.default_rng(5)
    img = rng.integers(0, 256, (67, 131, 3), dtype=np.uint8)
    img = img if dtype == np.uint8 else img.astype(np.float32) / 255
    want = pf.convert(img, to, preset="opencv", source="bgr")
    out = np.full_like(want, 7)
    got = pf.convert(img, to, preset="opencv", source="bgr", out=out)
    assert got is out
    np.testing.assert_array_equal(out, want)
    # And back, into a non-contiguous destination.
    if to not in ("grey", "opponent"):
        back = pf.convert(want, "rgb", source=to, preset="opencv")
        wide = np.zeros((67, 262, 3), back.dtype)
        pf.convert(want, "rgb", source=to, preset="opencv", out=wide[:, ::2])
        np.testing.assert_array_equal(wide[:, ::2], back)
        assert not wide[:, 1::2].any()


def test_out_errors():
    img = np.zeros((4, 5, 3), np.float32)
    with pytest.raises(pf.ShapeError, match=r"\(4, 5, 3\) float32.*\(4, 6, 3\) float32"):
        pf.convert(img, "hsv", out=np.zeros((4, 6, 3), np.float32))
    # The right shape of another (supported) dtype is a dtype error, a
    # TypeError as every DTypeError.
    with pytest.raises(pf.DTypeError, match=r"expected \(4, 5, 3\) float32, got \(4, 5, 3\) uint8"):
        pf.convert(img, "hsv", out=np.zeros((4, 5, 3), np.uint8))
    with pytest.raises(pf.DTypeError, match="float64"):
        pf.convert(img, "hsv", out=np.zeros((4, 5, 3)))
    with pytest.raises(pf.DTypeError, match="numpy array"):
        pf.convert(img, "hsv", out=[[0.0]])
    with pytest.raises(pf.ParameterError, match="shares memory"):
        pf.convert(img, "hsv", out=img)
    ro = np.zeros((4, 5, 3), np.float32)
    ro.flags.writeable = False
    with pytest.raises(pf.ParameterError, match="not writeable"):
        pf.convert(img, "hsv", out=ro)
    # Nothing written on error.
    keep = np.full((4, 6, 3), 3.0, np.float32)
    with pytest.raises(pf.ShapeError):
        pf.convert(img, "hsv", out=keep)
    assert (keep == 3.0).all()


def test_out_with_16_bit_and_strided_input():
    rng = np.random.default_rng(9)
    img16 = rng.integers(0, 65536, (20, 30, 3), dtype=np.uint16)
    want = pf.convert(img16, "hsv")
    out = np.zeros_like(want)
    pf.convert(img16, "hsv", out=out)
    np.testing.assert_array_equal(out, want)
    img8 = rng.integers(0, 256, (20, 60, 3), dtype=np.uint8)[:, ::2]  # not contiguous
    want = pf.convert(np.ascontiguousarray(img8), "ycbcr", preset="opencv")
    out = np.zeros_like(want)
    pf.convert(img8, "ycbcr", preset="opencv", out=out)
    np.testing.assert_array_equal(out, want)
