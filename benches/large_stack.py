"""A stack larger than the memory budget: 40 x 6000x4000 16-bit grey PNGs, in memory and in bands.

Usage: python benches/large_stack.py [--dir /tmp/photoform-large] [--size 6000x4000] [--lights 39]
                                     [--max-memory 1G] [--keep]

Renders the scene with ``photoform render`` (bumps, 16-bit PNG), removes
its ground-truth normal map (loading it would take 12 bytes a pixel of the
budget), then runs ``benches/memory.py --large`` on it: ``photoform ps``
in memory and with ``--max-memory``, the peak RSS of each, the time
ratio, and whether the two normal maps are equal bit for bit. Needs about
2.5 GB of disk; the folder is removed unless ``--keep``.
"""

import argparse
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dir", default="/tmp/photoform-large")
    ap.add_argument("--size", default="6000x4000")
    ap.add_argument("--lights", type=int, default=39, help="ring lights (plus one frontal)")
    ap.add_argument("--max-memory", default="1G")
    ap.add_argument("--bin", default=str(ROOT / "target" / "release" / "photoform"))
    ap.add_argument("--keep", action="store_true")
    args = ap.parse_args()
    d = Path(args.dir)
    scene = d / "bumps"
    try:
        if not (scene / "lights.txt").is_file():
            d.mkdir(parents=True, exist_ok=True)
            t0 = time.perf_counter()
            subprocess.run([args.bin, "render", "-o", str(scene), "--shape", "bumps", "--size", args.size,
                            "--lights", str(args.lights), "--bits", "16", "-q"], check=True)
            print(f"rendered {args.size} x {args.lights + 1} in {time.perf_counter() - t0:.0f} s")
        for gt in scene.glob("normals_gt.*"):
            gt.unlink()
        subprocess.run([sys.executable, str(ROOT / "benches" / "memory.py"), "--bin", args.bin,
                        "--large", str(scene), "--max-memory", args.max_memory], check=True)
    finally:
        if not args.keep:
            shutil.rmtree(d, ignore_errors=True)


if __name__ == "__main__":
    main()
