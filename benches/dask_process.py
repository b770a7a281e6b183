"""photoform.dask.process on a 2-worker LocalCluster against the sequential CLI, one run.

Usage: python benches/dask_process.py [--datasets 20] [--size 256] [--lights 24] [--method least-squares]

Renders the datasets once (photoform render), then times
``photoform ps D1 ... DN -o A`` (one process, the datasets one after
another, each solved on every core) and ``photoform.dask.process`` with a
LocalCluster of two single-threaded worker processes, and prints the
ratio. Also times the chunked solve of one stack as a dask array against
the in-memory call (best of three each, after a warm-up call).
"""

import argparse
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

import photoform as pf
import photoform.dask as pfd
import timing

ROOT = Path(__file__).resolve().parents[1]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--datasets", type=int, default=20)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--lights", type=int, default=24)
    ap.add_argument("--method", default="least-squares")
    ap.add_argument("--bin", default=str(ROOT / "target" / "release" / "photoform"))
    args = ap.parse_args()
    import dask
    import dask.array as da
    import distributed

    tmp = Path(tempfile.mkdtemp())
    try:
        base = tmp / "base"
        subprocess.run([args.bin, "render", "-o", str(base), "--shape", "bumps", "--size", str(args.size),
                        "--lights", str(args.lights), "-q"], check=True)
        sets = []
        for i in range(args.datasets):
            d = tmp / "in" / f"scene{i:02d}"
            shutil.copytree(base, d)
            sets.append(d)
        t0 = time.perf_counter()
        subprocess.run([args.bin, "ps", *map(str, sets), "-o", str(tmp / "cli"), "-q", "--method", args.method],
                       check=True)
        t_cli = time.perf_counter() - t0
        with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                      dashboard_address=None) as cluster, distributed.Client(cluster) as client:
            client.run(lambda: None)  # workers up
            t0 = time.perf_counter()
            r = pfd.process(sets, tmp / "dask", client, args=["--method", args.method], progress=False)
            t_dask = time.perf_counter() - t0
        assert r.ok, r.failures
        print(f"{args.datasets} datasets {args.size}x{args.size}x{args.lights + 1}, {args.method}, "
              f"{os.cpu_count()} cores")
        print(f"  photoform ps (sequential CLI):          {t_cli:7.2f} s")
        print(f"  photoform.dask.process (2 workers):     {t_dask:7.2f} s   ratio dask / CLI {t_dask / t_cli:.2f}")

        scene = pf.render("bumps", size=(1024, 1024), n_lights=40, elevation=45.0)
        stack = da.from_array(scene.images, chunks=(41, 256, 256))
        whole = pf.photometric_stereo(scene.images, scene.lights, method=args.method)
        n, a, m = dask.compute(*pfd.photometric_stereo(stack, scene.lights, method=args.method),
                               scheduler="threads")
        same = np.array_equal(n, whole.normals, equal_nan=True)
        # Best of three after a warm-up call each (the first call pays the
        # pool's start and the graph's first build); the dask side includes
        # building the graph, as a user's call does.
        t_mem = timing.best(lambda: pf.photometric_stereo(scene.images, scene.lights, method=args.method), 3)
        t_chunk = timing.best(lambda: dask.compute(
            *pfd.photometric_stereo(stack, scene.lights, method=args.method), scheduler="threads"), 3)
        print(f"  chunked solve 41x1024x1024 in 16 chunks: {t_chunk:7.3f} s, in memory {t_mem:7.3f} s, "
              f"ratio {t_chunk / t_mem:.2f} (best of 3 each), equal: {same}")
    finally:
        shutil.rmtree(tmp)


if __name__ == "__main__":
    main()
