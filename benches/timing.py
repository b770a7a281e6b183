"""Shared timing helper of the comparison scripts."""

import time


def best(f, repeat):
    """Best wall time of `repeat` calls of `f` (after one warm-up call), in seconds."""
    f()
    t = []
    for _ in range(repeat):
        s = time.perf_counter()
        f()
        t.append(time.perf_counter() - s)
    return min(t)
