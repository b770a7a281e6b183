"""Side-by-side timing of colour conversions: OpenCV cvtColor, scikit-image
and photoform on one 3840x2160 image, in one run, with the ratios.

Usage: python benches/compare_colour.py [--repeat N] [--image PATH]

Each library runs with the preset that makes photoform's output match it
(`preset="opencv"` against OpenCV, `preset="skimage"` against
scikit-image), allocation of the output included for all. scikit-image is
timed once (it takes seconds). The image is peppers.png tiled to 4K when
../shared/data is present, otherwise a smooth random scene.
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

    rows = [
        ("HSV uint8", lambda: cv2.cvtColor(img8, cv2.COLOR_RGB2HSV), lambda: pf.convert(img8, "hsv", preset="opencv"), None),
        ("YCrCb uint8", lambda: cv2.cvtColor(img8, cv2.COLOR_RGB2YCrCb), lambda: pf.convert(img8, "ycbcr", preset="opencv"), None),
        ("HSV float32", lambda: cv2.cvtColor(img32, cv2.COLOR_RGB2HSV), lambda: pf.convert(img32, "hsv", preset="opencv"),
         lambda: skc.rgb2hsv(img32)),
        ("YCrCb float32", lambda: cv2.cvtColor(img32, cv2.COLOR_RGB2YCrCb), lambda: pf.convert(img32, "ycbcr", preset="opencv"),
         lambda: skc.rgb2ycbcr(img32)),
        ("HLS float32", lambda: cv2.cvtColor(img32, cv2.COLOR_RGB2HLS), lambda: pf.convert(img32, "hsl", preset="opencv"), None),
        ("Lab float32 (sRGB)", lambda: cv2.cvtColor(img32, cv2.COLOR_RGB2Lab), lambda: pf.convert(img32, "lab", preset="opencv", encoding="srgb"),
         lambda: skc.rgb2lab(img32)),
    ]
    print(f"{'conversion':<20} {'OpenCV ms':>10} {'photoform ms':>13} {'ratio':>7} {'Gpix/s':>7} {'skimage ms':>11} {'ratio':>7}")
    for name, cv, ours, sk in rows:
        t_cv = best(cv, a.repeat)
        t_pf = best(ours, a.repeat)
        line = f"{name:<20} {t_cv * 1e3:10.2f} {t_pf * 1e3:13.2f} {t_cv / t_pf:6.2f}x {mpix / t_pf / 1e3:7.2f}"
        if sk is not None:
            t_sk = best(sk, 1)
            line += f" {t_sk * 1e3:11.0f} {t_sk / t_pf:6.0f}x"
        print(line)
    print("ratio = other time / photoform time (>1: photoform faster)")


if __name__ == "__main__":
    main()
