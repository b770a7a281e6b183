"""Writes the seed inputs of the fuzz corpora (fuzz/corpus/<target>/seed-*).

Every seed is made here, from numpy, scipy, Pillow and photoform itself: no
third-party data. Run once; the fuzzer grows the corpora from these.

    target/test-venv/bin/python fuzz/make_seeds.py target/release/photoform
"""

import io
import pathlib
import subprocess
import sys
import tempfile

import numpy as np
import scipy.io
from PIL import Image

root = pathlib.Path(__file__).resolve().parent / "corpus"
photoform = sys.argv[1] if len(sys.argv) > 1 else "photoform"


def seed(target: str, name: str, data: bytes) -> None:
    d = root / target
    d.mkdir(parents=True, exist_ok=True)
    (d / f"seed-{name}").write_bytes(data)


seed("lights_txt", "plain", b"001.png 0 0 1\n002.png 0.5 0 0.8\n003.png 0 0.5 0.8\n")
seed("lights_txt", "grey", b"# comment\na.png 0 0 1 2\nb.png 1 0 1 1.5 # x\nc.png 0 1 1 1\n")
seed("lights_txt", "rgb", b"a.png 0 0 1 1 1 1\nb.png 1 0 1 1 2 3\nc.png 0 1 1 .5 .5 .5\nd.png -1 -1 1 1 1 1\n")
seed("lights_txt", "bad", b"a.png 0 0 0\nb.png nan 0 1\nc.png 1 2\n")
seed("diligent_txt", "ok", b"001.png\n002.png\n003.png\n\x00-0.1 0.2 0.97\n0 0 1\n0.3 -0.1 0.95\n")
seed("diligent_txt", "comments", b"a\n\nb\n\x00# header\n1 2 3 # c\n4 5 6\n")
seed("camera_txt", "k", b"3772.08 0 305.875\n0 3759.01 255.125\n0 0 1\n")
seed("camera_txt", "list", b"500,500,320,240")
seed("camera_txt", "skew", b"1 0.5 2\n0 1 3\n0 0 1.0000000001\n")
seed("illuminants_csv", "header", b"file,r,g,b\na.png,0.3,0.4,0.3\nb.png;1;2;3\n")
seed("illuminants_csv", "tabs", b"# gt\nx.npy\t0.2\t0.5\t0.3\n")
seed("dataset_names", "exercise", b"Sphere_-1.0_0.5.png\nSphere_0_0.png\nmask.png\n")
seed("dataset_names", "yale", b"yaleB02_P00A+000E+00.pgm\nyaleB02_P00A-035E+40.pgm\nyaleB02_P00_Ambient.pgm\n")
seed("dataset_names", "generic", b"lights.txt\n001.png\nfilenames.txt\nlight_directions.txt\n")

for i, (a, kw) in enumerate(
    [
        (np.arange(12.0).reshape(2, 3, 2), {}),
        (np.ones((3, 4, 3)), {"do_compression": True}),
        (np.arange(6, dtype=np.int32).reshape(2, 3), {}),
        (np.array([[1.5, -2.0]], dtype=np.float32), {"do_compression": True}),
    ]
):
    buf = io.BytesIO()
    scipy.io.savemat(buf, {"Normal_gt": a, "x": np.uint8(7)}, **kw)
    seed("mat", f"{i}", buf.getvalue())

for i, a in enumerate(
    [
        np.arange(6, dtype="<f4").reshape(2, 3),
        np.asfortranarray(np.arange(6, dtype="<f8").reshape(3, 2)),
        np.array([0.2, 0.5, 0.3]),
        np.arange(4, dtype=">u2"),
        np.zeros((2, 2, 3), dtype=np.uint8),
        np.array(3.0),
    ]
):
    buf = io.BytesIO()
    np.save(buf, a)
    seed("npy", f"{i}", buf.getvalue())


def pil(img: Image.Image, fmt: str, **kw) -> bytes:
    buf = io.BytesIO()
    img.save(buf, format=fmt, **kw)
    return buf.getvalue()


rng = np.random.default_rng(1)
rgb8 = Image.fromarray(rng.integers(0, 256, (5, 7, 3), dtype=np.uint8))
grey8 = Image.fromarray(rng.integers(0, 256, (6, 4), dtype=np.uint8))
grey16 = Image.fromarray(rng.integers(0, 65536, (4, 5), dtype=np.uint16))
rgba = Image.fromarray(rng.integers(0, 256, (3, 3, 4), dtype=np.uint8))
seed("pgm", "p5", pil(grey8, "PPM"))
seed("pgm", "p6", pil(rgb8, "PPM"))
seed("pgm", "p2", b"P2\n3 2\n255\n0 128 255\n1 2 3\n")
seed("pgm", "p5-16", b"P5\n2 1\n65535\n\x01\x00\xff\xff")
for name, img in [("rgb8", rgb8), ("grey8", grey8), ("grey16", grey16), ("rgba", rgba)]:
    seed("png", name, pil(img, "PNG"))
    seed("image", f"png-{name}", pil(img, "PNG"))
seed("png", "palette", pil(rgb8.convert("P"), "PNG"))
seed("image", "jpeg", pil(rgb8, "JPEG", quality=80))
seed("image", "tiff", pil(rgb8, "TIFF"))
seed("image", "pgm", pil(grey8, "PPM"))

# EXR from photoform itself: a float render (RGB) and a depth map (one channel).
with tempfile.TemporaryDirectory() as t:
    t = pathlib.Path(t)
    subprocess.run(
        [photoform, "render", "--size", "6x5", "--lights", "3", "--bits", "32",
         "--albedo", "0.2,0.5,0.9", "-o", str(t / "r")],
        check=True, capture_output=True,
    )
    subprocess.run(
        [photoform, "integrate", str(t / "r" / "normals_gt.png"), "--no-mesh",
         "-o", str(t / "i")],
        check=True, capture_output=True,
    )
    for name, p in [("rgb", t / "r" / "001.exr"), ("depth", t / "i" / "depth.exr")]:
        seed("exr", name, p.read_bytes())
        seed("image", f"exr-{name}", p.read_bytes())
print("seeds written to", root)
