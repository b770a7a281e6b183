"""Shared timing helper of the comparison scripts."""

import time

#: Seconds to wait before timing a function: the worker threads of the
#: library timed before (OpenBLAS's, rayon's) keep spinning for a while after
#: their last call and take the cores from whatever runs next. Measured
#: here: photoform's least squares takes 16-17 ms for the first ~0.1 s after
#: a numpy float32 matmul and 9.5 ms once OpenBLAS's threads are parked.
SETTLE = 0.3


def best(f, repeat):
    """Best wall time of `repeat` calls of `f` (after a pause of SETTLE and
    one warm-up call), in seconds."""
    time.sleep(SETTLE)
    f()
    return fastest(f, repeat)


def fastest(f, calls):
    """Best wall time of `calls` calls of `f`, in seconds, no pause."""
    t = []
    for _ in range(calls):
        s = time.perf_counter()
        f()
        t.append(time.perf_counter() - s)
    return min(t)


def paired(ref, ours, rounds, inner=3):
    """Times `ref` against `ours` interleaved, so both see the same machine.

    `rounds` rounds; in each, after a pause of SETTLE, the best of `inner`
    calls of one function, then after another pause the best of `inner`
    calls of the other (which goes first alternates). One warm-up call of
    each first. Returns `(ref_best, ours_best, ratios)`: the best wall times
    over all rounds, in seconds, and each round's `ref / ours` ratio. On a
    shared machine a slow spell then hits one round of both sides, not all
    of one side's calls, so the median of the rounds' ratios is the figure
    to quote."""
    ref()
    ours()
    t_ref, t_ours, ratios = [], [], []
    for r in range(rounds):
        times = {}
        for name, f in ((("ref", ref), ("ours", ours)) if r % 2 == 0 else (("ours", ours), ("ref", ref))):
            time.sleep(SETTLE)
            times[name] = fastest(f, inner)
        t_ref.append(times["ref"])
        t_ours.append(times["ours"])
        ratios.append(times["ref"] / times["ours"])
    return min(t_ref), min(t_ours), ratios
