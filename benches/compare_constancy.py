"""Side-by-side timing of Grey-World estimate + correction: photoform,
numpy and OpenCV's xphoto GrayworldWB, on one 3840x2160 image, one run.

Usage: python benches/compare_constancy.py [--repeat N]

* float32: photoform vs the straightforward numpy implementation (mask of
  usable pixels, channel means, gains, multiply);
* uint8: photoform (8-bit sums, one lookup table per channel) vs
  cv2.xphoto.createGrayworldWB() (its default saturation threshold) and numpy.
"""

import argparse

import numpy as np

import photoform as pf
from timing import best


def numpy_grey_world(img, saturation=0.95):
    m = img.max(axis=2)
    valid = (m < saturation) & (m > 0)
    e = img[valid].mean(axis=0, dtype=np.float64)  # float32 accumulation drifts over 8M pixels
    e = e / np.linalg.norm(e)
    y = 0.2126 * e[0] + 0.7152 * e[1] + 0.0722 * e[2]
    return img * (y / e).astype(np.float32)


def numpy_grey_world_u8(img):
    m = img.max(axis=2)
    valid = (m < 243) & (m > 0)
    e = img[valid].mean(axis=0, dtype=np.float64)
    y = 0.2126 * e[0] + 0.7152 * e[1] + 0.0722 * e[2]
    return np.clip(np.round(img * (y / e)), 0, 255).astype(np.uint8)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=7)
    a = ap.parse_args()
    rng = np.random.default_rng(0)
    h, w = 2160, 3840
    # A smooth random scene under a warm light.
    base = rng.random((h // 8, w // 8, 3)).astype(np.float32)
    img = np.repeat(np.repeat(base, 8, axis=0), 8, axis=1) * np.array([0.9, 0.7, 0.5], np.float32)
    img32 = np.ascontiguousarray(img)
    img8 = np.round(img32 * 255).astype(np.uint8)
    print(f"image {w}x{h}; float32 {img32.nbytes / 1e6:.0f} MB, uint8 {img8.nbytes / 1e6:.0f} MB")

    def ours32():
        e = pf.estimate_illuminant(img32)
        return pf.correct(img32, e)

    def ours8():
        e = pf.estimate_illuminant(img8)
        return pf.correct(img8, e, dtype="uint8")

    ref = numpy_grey_world(img32)
    assert np.allclose(ours32(), ref, rtol=1e-4, atol=1e-5)
    t_np32, t_pf32 = best(lambda: numpy_grey_world(img32), a.repeat), best(ours32, a.repeat)
    print(f"{'float32 grey-world estimate+correct':44s} numpy {t_np32 * 1e3:8.1f} ms  photoform {t_pf32 * 1e3:7.1f} ms  ratio {t_np32 / t_pf32:5.1f}x")
    t_np8 = best(lambda: numpy_grey_world_u8(img8), a.repeat)
    t_pf8 = best(ours8, a.repeat)
    try:
        import cv2

        wb = cv2.xphoto.createGrayworldWB()
        bgr = np.ascontiguousarray(img8[..., ::-1])
        t_cv = best(lambda: wb.balanceWhite(bgr), a.repeat)
        print(f"{'uint8 grey-world estimate+correct':44s} OpenCV {t_cv * 1e3:7.1f} ms  photoform {t_pf8 * 1e3:7.1f} ms  ratio {t_cv / t_pf8:5.1f}x")
    except (ImportError, AttributeError):
        print("(cv2.xphoto not available: pip install opencv-contrib-python-headless)")
    print(f"{'uint8 grey-world estimate+correct':44s} numpy  {t_np8 * 1e3:7.1f} ms  photoform {t_pf8 * 1e3:7.1f} ms  ratio {t_np8 / t_pf8:5.1f}x")


if __name__ == "__main__":
    main()
