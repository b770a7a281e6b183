"""Side-by-side timing of colour conversions: OpenCV cvtColor, scikit-image
and photoform on one 3840x2160 image, in one run, with the ratios.

Usage: python benches/compare_colour.py [--repeat N] [--image PATH]

Each library runs with the preset that makes photoform's output match it
(`preset="opencv"` against OpenCV, `preset="skimage"` against
scikit-image). Two comparisons with OpenCV: each call allocating its output
(the usual call), and each writing into a preallocated array (OpenCV's
`dst=`, photoform's `out=`). scikit-image is timed once (it takes
seconds). The image is peppers.png tiled to 4K when ../shared/data is
present, otherwise a smooth random scene. A second table times the way
back to RGB (OpenCV's inverse codes, scikit-image's hsv2rgb and lab2rgb).
"""

import argparse
import pathlib

import numpy as np

import photoform as pf
from timing import best


def main():
    import cv2
    import skimage.color as skc

    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=9)
    ap.add_argument("--image", type=pathlib.Path,
                    default=pathlib.Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "cv1" / "colorspace" / "peppers.png")
    a = ap.parse_args()
    h, w = 2160, 3840
    if a.image.exists():
        src = cv2.cvtColor(cv2.imread(str(a.image)), cv2.COLOR_BGR2RGB)
        reps = (-(-h // src.shape[0]), -(-w // src.shape[1]), 1)
        img8 = np.ascontiguousarray(np.tile(src, reps)[:h, :w])
    else:
        rng = np.random.default_rng(0)
        base = rng.integers(0, 256, (h // 8, w // 8, 3), dtype=np.uint8)
        img8 = np.ascontiguousarray(np.repeat(np.repeat(base, 8, axis=0), 8, axis=1))
    img32 = img8.astype(np.float32) / 255
    print(f"image {w}x{h} ({a.image.name if a.image.exists() else 'synthetic'}); "
          f"OpenCV threads {cv2.getNumThreads()}")
    mpix = h * w / 1e6

    def pair(code, space, img, **kw):
        dst = cv2.cvtColor(img, code)
        out = np.empty_like(pf.convert(img, space, preset="opencv", **kw))
        return (lambda: cv2.cvtColor(img, code),
                lambda: pf.convert(img, space, preset="opencv", **kw),
                lambda: cv2.cvtColor(img, code, dst=dst),
                lambda: pf.convert(img, space, preset="opencv", out=out, **kw))

    rows = [
        ("HSV uint8", pair(cv2.COLOR_RGB2HSV, "hsv", img8), None),
        ("YCrCb uint8", pair(cv2.COLOR_RGB2YCrCb, "ycbcr", img8), None),
        ("HLS uint8", pair(cv2.COLOR_RGB2HLS, "hsl", img8), None),
        ("HSV float32", pair(cv2.COLOR_RGB2HSV, "hsv", img32), lambda: skc.rgb2hsv(img32)),
        ("YCrCb float32", pair(cv2.COLOR_RGB2YCrCb, "ycbcr", img32), lambda: skc.rgb2ycbcr(img32)),
        ("HLS float32", pair(cv2.COLOR_RGB2HLS, "hsl", img32), None),
        ("Lab float32 (sRGB)", pair(cv2.COLOR_RGB2Lab, "lab", img32, encoding="srgb"), lambda: skc.rgb2lab(img32)),
        ("grey uint8", pair(cv2.COLOR_RGB2GRAY, "grey", img8), None),
        ("grey float32", pair(cv2.COLOR_RGB2GRAY, "grey", img32), lambda: skc.rgb2gray(img32)),
        ("Lab uint8 (sRGB)", pair(cv2.COLOR_RGB2Lab, "lab", img8, encoding="srgb"), None),
    ]
    print(f"{'':<20} {'allocating':^31} {'preallocated (dst= / out=)':^31}")
    print(f"{'conversion':<20} {'OpenCV':>8} {'ours':>8} {'ratio':>7} {'Gpx/s':>6} "
          f"{'OpenCV':>8} {'ours':>8} {'ratio':>7} {'Gpx/s':>6} {'skimage':>9} {'ratio':>6}")
    for name, (cv, ours, cv_dst, ours_out), sk in rows:
        t = [best(f, a.repeat) for f in (cv, ours, cv_dst, ours_out)]
        line = f"{name:<20}"
        for t_cv, t_pf in ((t[0], t[1]), (t[2], t[3])):
            line += f" {t_cv * 1e3:8.2f} {t_pf * 1e3:8.2f} {t_cv / t_pf:6.2f}x {mpix / t_pf / 1e3:6.2f}"
        if sk is not None:
            t_sk = best(sk, 1)
            line += f" {t_sk * 1e3:9.0f} {t_sk / t[1]:5.0f}x"
        print(line)
    print("times in ms, best of --repeat; ratio = other time / photoform time (>1: photoform faster);")
    print("the scikit-image ratio is against photoform allocating")

    # The way back: each space's own output (OpenCV's, so both start from
    # the same samples) to RGB, allocating; `diff` is the largest difference
    # of the two results (8-bit: levels).
    def back(code, space, img, sk=None):
        x = cv2.cvtColor(img, code[0])
        y = None if sk is None else pf.convert(img, space, preset="skimage")
        return (lambda: cv2.cvtColor(x, code[1]),
                lambda: pf.convert(x, "rgb", source=space, preset="opencv"),
                None if sk is None else (lambda: sk(y)))

    inverse = [
        ("HSV uint8", back((cv2.COLOR_RGB2HSV, cv2.COLOR_HSV2RGB), "hsv", img8)),
        ("YCrCb uint8", back((cv2.COLOR_RGB2YCrCb, cv2.COLOR_YCrCb2RGB), "ycbcr", img8)),
        ("HLS uint8", back((cv2.COLOR_RGB2HLS, cv2.COLOR_HLS2RGB), "hsl", img8)),
        ("Lab uint8 (sRGB)", back((cv2.COLOR_RGB2Lab, cv2.COLOR_Lab2RGB), "lab", img8)),
        ("HSV float32", back((cv2.COLOR_RGB2HSV, cv2.COLOR_HSV2RGB), "hsv", img32, skc.hsv2rgb)),
        ("YCrCb float32", back((cv2.COLOR_RGB2YCrCb, cv2.COLOR_YCrCb2RGB), "ycbcr", img32)),
        ("HLS float32", back((cv2.COLOR_RGB2HLS, cv2.COLOR_HLS2RGB), "hsl", img32)),
        ("Lab float32 (sRGB)", back((cv2.COLOR_RGB2Lab, cv2.COLOR_Lab2RGB), "lab", img32, skc.lab2rgb)),
    ]
    print()
    print(f"{'back to RGB':<20} {'OpenCV':>8} {'ours':>8} {'ratio':>7} {'diff':>8} {'skimage':>9} {'ratio':>6}")
    for name, (cv, ours, sk) in inverse:
        diff = np.abs(cv().astype(np.float64) - ours().astype(np.float64)).max()
        t_cv, t_pf = best(cv, a.repeat), best(ours, a.repeat)
        line = f"{name:<20} {t_cv * 1e3:8.2f} {t_pf * 1e3:8.2f} {t_cv / t_pf:6.2f}x {diff:8.2g}"
        if sk is not None:
            t_sk = best(sk, 1)
            line += f" {t_sk * 1e3:9.0f} {t_sk / t_pf:5.0f}x"
        print(line)
    print("the inverse of each space's OpenCV output; ratio = OpenCV (or scikit-image) time / photoform time")

    # Conversions OpenCV has no call for: the numpy formula a script would
    # write (float32 throughout, as photoform computes), same image.
    def decode(a):
        return np.where(a <= 0.04045, a / np.float32(12.92),
                        ((a + np.float32(0.055)) / np.float32(1.055)) ** np.float32(2.4))

    def encode(a):
        return np.where(a <= 0.0031308, a * np.float32(12.92),
                        np.float32(1.055) * a ** np.float32(1 / 2.4) - np.float32(0.055))

    def normalised(a):
        s = a.sum(axis=2, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(s != 0, a / s, np.float32(1 / 3))

    opp = np.array([[1, -1, 0], [1, 1, -2], [1, 1, 1]], np.float32) / np.sqrt(
        np.array([[2], [6], [3]], np.float32))
    lin32 = decode(img32).astype(np.float32)
    extra = [
        ("sRGB decode float32", "linear", img32, lambda: decode(img32)),
        ("sRGB decode uint8", "linear", img8, lambda: decode(img8.astype(np.float32) / 255)),
        ("sRGB encode float32", "srgb", lin32, lambda: encode(lin32)),
        ("normalised float32", "normalised-rgb", img32, lambda: normalised(img32)),
        ("opponent float32", "opponent", img32, lambda: img32 @ opp.T),
    ]
    print()
    print(f"{'conversion':<20} {'numpy':>8} {'ours':>8} {'ratio':>7}")
    for name, space, img, np_f in extra:
        # The same values first (the comparison is of equal work).
        np.testing.assert_allclose(pf.convert(img, space), np_f(), rtol=1e-5, atol=1e-6, err_msg=name)
        t_np, t_pf = best(np_f, a.repeat), best(lambda: pf.convert(img, space), a.repeat)
        print(f"{name:<20} {t_np * 1e3:8.2f} {t_pf * 1e3:8.2f} {t_np / t_pf:6.2f}x")
    print("numpy: the formula on the whole array; ratio = numpy time / photoform time")


if __name__ == "__main__":
    main()
