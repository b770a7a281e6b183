"""Learned colour constancy side by side: photoform's FFCC against OpenCV
xphoto's learning-based white balance (Cheng et al. 2015, its built-in
model), in one run on the same images.

Usage: python benches/compare_ffcc.py [--repeat N] [--data DIR] [--bin PATH]

* per 64x64 image: every one of the 327 cc2018-dev + cc2018-5d thumbnails,
  photoform.estimate_illuminant(img, "ffcc") against
  cv2.xphoto.LearningBasedWB.balanceWhite on the same pixels as uint16 BGR
  (its illuminant read back from the gains it applied);
* per 3840x2160 image: a thumbnail blown up to 4K (float32 for photoform,
  uint16 for OpenCV);
* training: `photoform constancy train` on the 327 images (reading them
  included), and its 3-fold cross-validation. OpenCV ships no trainer in
  its API (its model is trained offline by a separate script), so there is
  no side-by-side training figure.
* accuracy on the same 327 images. Both built-in models saw Gehler-Shi
  images in training, so these are not held-out figures; photoform's
  held-out (cross-validated) figure is printed by `train --folds 3`.
"""

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import photoform as pf
from timing import best

ROOT = Path(__file__).resolve().parent.parent


def angle(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    c = a @ b / np.linalg.norm(a) / np.linalg.norm(b)
    return float(np.degrees(np.arccos(np.clip(c, -1, 1))))


def load(data):
    items = []
    for sub in ("cc2018-dev", "cc2018-5d"):
        for f in sorted((data / sub / "data").glob("*.npy")):
            items.append((np.load(f).astype(np.float32), np.load(data / sub / "labels" / f.name)))
    return items


def opencv_estimate(wb, rgb16):
    """OpenCV's illuminant: the inverse of the per-channel gains it applied."""
    out = wb.balanceWhite(np.ascontiguousarray(rgb16[..., ::-1]))[..., ::-1].astype(np.float64)
    src = rgb16.astype(np.float64)
    ok = (src.max(axis=2) < 0.95 * 65535) & (src.min(axis=2) > 0) & (out.max(axis=2) < 65535)
    g = out[ok].sum(axis=0) / src[ok].sum(axis=0)
    return 1.0 / g


def stats(errs):
    e = np.sort(np.asarray(errs))
    q1, q2, q3 = np.quantile(e, [0.25, 0.5, 0.75])
    return f"mean {e.mean():.2f}  median {q2:.2f}  trimean {(q1 + 2 * q2 + q3) / 4:.2f}"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--data", default=os.environ.get("PHOTOFORM_DATA", ROOT.parent / "shared" / "data"))
    ap.add_argument("--bin", default=os.environ.get("PHOTOFORM_BIN", ROOT / "target" / "release" / "photoform"))
    a = ap.parse_args()
    data = Path(a.data)
    items = load(data)
    imgs = [i for i, _ in items]
    imgs16 = [np.round(np.clip(i, 0, 1) * 65535).astype(np.uint16) for i in imgs]
    n = len(items)
    print(f"{n} images of {imgs[0].shape[1]}x{imgs[0].shape[0]}; photoform {pf.__version__}, threads {pf.get_num_threads()}")
    try:
        import cv2

        wb = cv2.xphoto.createLearningBasedWB()
        wb.setSaturationThreshold(0.95)
        wb.setRangeMaxVal(65535)
    except (ImportError, AttributeError):
        wb = None
        print("(cv2.xphoto not available: pip install opencv-contrib-python-headless)")

    ours = [pf.estimate_illuminant(i, "ffcc") for i in imgs]
    t_pf = best(lambda: [pf.estimate_illuminant(i, "ffcc") for i in imgs], a.repeat) / n
    print(f"accuracy on the 327 (both models saw Gehler-Shi in training): photoform ffcc  {stats([angle(e, t) for e, (_, t) in zip(ours, items)])}")
    if wb is not None:
        theirs = [opencv_estimate(wb, i) for i in imgs16]
        print(f"accuracy on the 327 (both models saw Gehler-Shi in training): OpenCV learning {stats([angle(e, t) for e, (_, t) in zip(theirs, items)])}")
        t_cv = best(lambda: [wb.balanceWhite(np.ascontiguousarray(i[..., ::-1])) for i in imgs16], a.repeat) / n
        print(f"{'estimate per 64x64 image':36s} OpenCV {t_cv * 1e6:9.0f} us  photoform {t_pf * 1e6:7.0f} us  ratio {t_cv / t_pf:5.1f}x")
    else:
        print(f"{'estimate per 64x64 image':36s} photoform {t_pf * 1e6:7.0f} us")

    big = np.ascontiguousarray(np.repeat(np.repeat(imgs[0], 34, axis=0), 60, axis=1)[:2160, :3840])
    big16 = np.round(np.clip(big, 0, 1) * 65535).astype(np.uint16)
    t_pf4 = best(lambda: pf.estimate_illuminant(big, "ffcc"), a.repeat)
    if wb is not None:
        bgr = np.ascontiguousarray(big16[..., ::-1])
        t_cv4 = best(lambda: wb.balanceWhite(bgr), a.repeat)
        print(f"{'estimate per 3840x2160 image':36s} OpenCV {t_cv4 * 1e3:9.1f} ms  photoform {t_pf4 * 1e3:7.1f} ms  ratio {t_cv4 / t_pf4:5.1f}x")
        print("  (OpenCV's figure includes applying the correction; photoform's is the estimate alone)")
    else:
        print(f"{'estimate per 3840x2160 image':36s} photoform {t_pf4 * 1e3:7.1f} ms")

    with tempfile.TemporaryDirectory() as tmp:
        cmd = [str(a.bin), "constancy", "train", str(data / "cc2018-dev"), str(data / "cc2018-5d"), "-o", f"{tmp}/m.pfcc"]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        t_train = time.perf_counter() - t0
        t0 = time.perf_counter()
        r = subprocess.run(cmd + ["--folds", "3", "--force"], check=True, capture_output=True, text=True)
        t_cv = time.perf_counter() - t0
    line = next((l for l in r.stdout.splitlines() if l.startswith("ffcc")), "")
    print(f"{'train on 327 images (with reading)':36s} photoform {t_train:6.1f} s   (OpenCV: no trainer in its API)")
    print(f"{'3-fold CV + final training':36s} photoform {t_cv:6.1f} s   held out: {re.sub(' +', ' ', line)}")


if __name__ == "__main__":
    sys.exit(main())
