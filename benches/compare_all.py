"""Every side-by-side comparison in one run, and one table of the ratios.

Usage: python benches/compare_all.py [--quick] [--only NAME,...]

Runs each comparison script of benches/ (photoform against numpy, OpenCV,
SciPy and scikit-image on the same data, in the same process) one after
another, then prints every line that reports a ratio, under the script's
name. ``--quick`` passes each script its short options (fewer repetitions,
``--skip-slow`` for the robust methods); the figures are noisier.
"""

import argparse
import re
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent

# (name, script, arguments, quick arguments)
SCRIPTS = [
    ("solve", "compare_solve.py", [], ["--repeat", "5"]),
    ("robust", "compare_robust.py", [], ["--skip-slow", "--repeat", "1"]),
    ("integrate", "compare_integrate.py", [], ["--repeat", "3"]),
    ("colour", "compare_colour.py", [], ["--repeat", "5"]),
    ("constancy", "compare_constancy.py", [], ["--repeat", "3"]),
    ("ffcc", "compare_ffcc.py", [], ["--repeat", "1"]),
    ("concurrency", "concurrency.py", [], ["--repeat", "5"]),
    ("dask", "dask_process.py", [], ["--datasets", "8"]),
    ("memory", "memory.py", [], []),
]

RATIO = re.compile(r"(\d+(?:\.\d+)?)x\b|ratio|\bok\b|MISSED|^(least-squares|shadow-trick|cauchy|lobes) +\d")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--only", help="comma-separated names: " + ",".join(s[0] for s in SCRIPTS))
    args = ap.parse_args()
    only = set(args.only.split(",")) if args.only else None
    table = []
    for name, script, full, quick in SCRIPTS:
        if only and name not in only:
            continue
        cmd = [sys.executable, str(HERE / script), *(quick if args.quick else full)]
        print(f"==> {name}: {' '.join(cmd[1:])}", flush=True)
        t0 = time.perf_counter()
        r = subprocess.run(cmd, capture_output=True, text=True, cwd=HERE)
        dt = time.perf_counter() - t0
        if r.returncode != 0:
            table.append((name, f"FAILED ({r.returncode}): {r.stderr.strip().splitlines()[-1:]}"))
            continue
        lines = [l.rstrip() for l in r.stdout.splitlines() if RATIO.search(l) and l.strip()]
        table.extend((name, l) for l in lines)
        print(f"    {len(lines)} lines with ratios, {dt:.0f} s", flush=True)
    print()
    print("| script | comparison (as the script prints it) |")
    print("|---|---|")
    for name, line in table:
        print(f"| {name} | `{line.strip()}` |")


if __name__ == "__main__":
    main()
