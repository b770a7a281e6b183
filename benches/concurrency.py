"""Concurrent calls from Python threads against the same calls in sequence.

Usage: python benches/concurrency.py [--threads 4] [--repeat 5] [--size 256x320] [--lights 40] [--warmup 2]

Four Python threads each call ``photometric_stereo`` on its own copy of a
rendered stack at once; the same four calls are then made one after
another. The ratio concurrent / sequential is printed per method as the
median over ``--repeat`` repetitions (1.0 means the threads share the
pool without contention: the work is the same, the cores are the same).
"""

import argparse
import statistics
import threading
import time

import numpy as np

import photoform as pf


def run_concurrent(stacks, lights, method):
    barrier = threading.Barrier(len(stacks) + 1)

    def work(s):
        barrier.wait()
        pf.photometric_stereo(s, lights, method=method)

    threads = [threading.Thread(target=work, args=(s,)) for s in stacks]
    for t in threads:
        t.start()
    barrier.wait()
    t0 = time.perf_counter()
    for t in threads:
        t.join()
    return time.perf_counter() - t0


def run_sequential(stacks, lights, method):
    t0 = time.perf_counter()
    for s in stacks:
        pf.photometric_stereo(s, lights, method=method)
    return time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=4)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--size", default="256x320", help="HxW of the rendered stack")
    ap.add_argument("--lights", type=int, default=40)
    ap.add_argument("--methods", default="least-squares,shadow-trick")
    ap.add_argument("--warmup", type=int, default=2, help="concurrent rounds before measuring (0: cold)")
    args = ap.parse_args()
    h, w = (int(v) for v in args.size.split("x"))
    scene = pf.render("bumps", size=(h, w), n_lights=args.lights, elevation=50.0)
    stacks = [np.array(scene.images, copy=True) for _ in range(args.threads)]
    print(f"{args.threads} stacks of {args.lights}x{w}x{h} float32, "
          f"{pf.get_num_threads() if hasattr(pf, 'get_num_threads') else '?'} photoform threads")
    print(f"{'method':<16} {'sequential s':>12} {'concurrent s':>12} {'ratio (median)':>15} {'ratios':>s}")
    for method in args.methods.split(","):
        # Warm up both ways: a fresh process's first concurrent calls fault in
        # each thread's memory (1.4-3.4x for the first repetitions).
        run_sequential(stacks[:1], scene.lights, method)
        for _ in range(args.warmup):
            run_concurrent(stacks, scene.lights, method)
        seq, con, ratios = [], [], []
        for _ in range(args.repeat):
            s = run_sequential(stacks, scene.lights, method)
            c = run_concurrent(stacks, scene.lights, method)
            seq.append(s)
            con.append(c)
            ratios.append(c / s)
        print(f"{method:<16} {statistics.median(seq):12.4f} {statistics.median(con):12.4f} "
              f"{statistics.median(ratios):15.2f}  " + " ".join(f"{r:.2f}" for r in ratios))


if __name__ == "__main__":
    main()
