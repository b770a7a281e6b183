"""photoform on Dask: chunked solves of dask arrays, and batches of datasets on a cluster.

Needs the optional extra ``pip install photoform[dask]`` (``dask[array]`` and
``distributed``); ``import photoform`` never does.

* :func:`photometric_stereo` solves a dask array ``(n, h, w[, c])`` chunked
  over ``h`` and ``w`` (any chunking of ``n`` and ``c`` is merged) with one
  task per spatial chunk through ``map_blocks`` (``map_overlap`` for
  ``lobes`` with ``lobe_propagate``, whose neighbour passes read the
  neighbours' normals). It is lazy, reads zarr stores and other dask
  sources chunk by chunk, and gives the same numbers as
  :func:`photoform.photometric_stereo` on the whole array (``lobes``: with
  ``lobe_profile=0``, as chunks run it).
* :func:`process` runs ``photoform ps`` on many dataset folders, one task
  per dataset on a ``distributed`` cluster, with the CLI's outputs and
  ``summary.json``; failures are collected and reported, not raised
  through the batch.

Threads: each photoform call already uses every core (see
:func:`photoform.set_num_threads`). Under Dask, give each worker one thread
(``LocalCluster(threads_per_worker=1)``) or give photoform one thread per
task; do not multiply the two.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Union

import numpy as np

try:
    import dask
    import dask.array as da
except ImportError:  # pragma: no cover - exercised without the extra
    raise ImportError(
        "photoform.dask needs dask: pip install 'photoform[dask]' (dask[array] and distributed)"
    ) from None

from . import _photoform as _pf

__all__ = ["photometric_stereo", "process", "BatchResult"]

_PIXEL_METHODS = {
    "least-squares", "shadow-trick", "threshold", "trimmed", "cauchy", "l1", "huber", "tukey",
}


def photometric_stereo(stack, lights, *, mask=None, method: str = "least-squares", **options):
    """Lazy :func:`photoform.photometric_stereo` of a dask array.

    Args:
        stack: dask array (or anything ``dask.array.asarray`` takes, e.g. a
            zarr array) of shape ``(n, h, w)`` or ``(n, h, w, c)``, of a
            dtype :func:`photoform.photometric_stereo` accepts. Chunks over
            ``n`` and ``c`` are merged: each task holds every image of its
            spatial chunk.
        lights: ``(n, 3)`` light directions (numpy).
        mask: optional ``(h, w)`` mask (numpy or dask); it is chunked like
            the stack.
        method: any per-pixel method (any spelling the in-memory call
            accepts), or ``lobes`` (without the profile
            pass, which needs the whole object: ``lobe_profile=0`` unless
            given, and a given one is refused; with ``lobe_propagate=N`` its
            neighbour passes read N pixels of overlap). ``low-rank`` works on the
            whole matrix and is refused: call photoform on a numpy array.
        **options: the keyword options of :func:`photoform.photometric_stereo`
            (``intensities``, ``shadow_threshold``, ``clip``, ...).

    Returns:
        ``(normals, albedo, mask)``: dask arrays ``(h, w, 3)`` float32,
        ``(h, w)`` or ``(h, w, 3)`` float32 (``colour="per-channel"`` on
        colour input), and ``(h, w)`` bool. Compute them together
        (``dask.compute(normals, albedo, mask)``) to solve each chunk once.

    Raises:
        ValueError: wrong dimensions, light count, or ``low-rank``.
    """
    stack = da.asarray(stack)
    if stack.ndim not in (3, 4):
        raise ValueError(f"stack: expected (n, h, w) or (n, h, w, c), got shape {stack.shape}")
    lights = np.asarray(lights, dtype=np.float64)
    if lights.shape != (stack.shape[0], 3):
        raise ValueError(f"lights: expected ({stack.shape[0]}, 3) for {stack.shape[0]} images, got {lights.shape}")
    # The core's name for any accepted spelling ("rpca", "non-lambertian",
    # "rgb", ...), so the methods treated apart below are recognised.
    method = _pf._canonical_name("method", method)
    if options.get("colour") is not None:
        options["colour"] = _pf._canonical_name("colour", options["colour"])
    if method == "low-rank":
        raise ValueError(
            "low-rank solves the whole stack as one matrix: chunks would change its answer; "
            "call photoform.photometric_stereo on a numpy array"
        )
    if method == "lobes":
        # The profile pass fits one falloff over the whole object: chunks
        # run lobes without it (its default is 1 on a numpy array).
        # (None is "the default" to photoform: here that is 0 too.)
        if options.get("lobe_profile") is None:
            options["lobe_profile"] = 0
    if method == "lobes" and int(options.get("lobe_profile", 0) or 0) > 0:
        raise ValueError(
            f"lobe_profile={options['lobe_profile']}: lobes' profile passes fit one diffuse profile over "
            "every pixel of the object, which chunks cannot share; call photoform.photometric_stereo on a "
            "numpy array, or pass lobe_profile=0"
        )
    if method != "lobes" and method not in _PIXEL_METHODS:
        # Let photoform name the valid methods.
        _pf.photometric_stereo(np.zeros((3, 1, 1), np.float32), np.eye(3), method=method)
    colour = stack.ndim == 4 and stack.shape[3] == 3
    per_channel = colour and options.get("colour", "grey") == "per-channel"
    ca = 3 if per_channel else 1
    merge = {0: -1}
    if stack.ndim == 4:
        merge[3] = -1
    stack = stack.rechunk(merge)
    h_chunks, w_chunks = stack.chunks[1], stack.chunks[2]
    if mask is not None:
        mask = da.asarray(mask).astype(bool)
        if mask.shape != stack.shape[1:3]:
            raise ValueError(f"mask: expected {stack.shape[1:3]}, got {mask.shape}")
        mask = mask.rechunk((h_chunks, w_chunks))
    depth = int(options.get("lobe_propagate") or 0) if method == "lobes" else 0
    width = 3 + ca + 1

    def solve_block(block, m=None):
        if block.dtype.kind in "ui" and not block.flags.c_contiguous:
            # An 8- or 16-bit stack is read in place only when C-ordered (a
            # strided view, as dask hands out a numpy array's chunks, would
            # go through a float32 copy: two or four times the bytes).
            block = np.ascontiguousarray(block)
        out = _pf.photometric_stereo(block, lights, mask=m, method=method, **options)
        albedo = out.albedo if out.albedo.ndim == 3 else out.albedo[..., None]
        return np.concatenate(
            [out.normals, albedo, out.mask[..., None].astype(np.float32)], axis=2
        ).astype(np.float32, copy=False)

    drop = [0] if stack.ndim == 3 else [0, 3]
    if depth > 0:
        # Overlap over h and w only; the neighbour pass reads `depth` pixels.
        spatial = {0: 0, 1: depth, 2: depth, **({3: 0} if stack.ndim == 4 else {})}
        arrays = [stack] if mask is None else [stack, mask]
        depths = spatial if mask is None else [spatial, {0: depth, 1: depth}]
        res = da.map_overlap(
            _overlap_solve(solve_block, depth, mask is not None),
            *arrays,
            depth=depths,
            boundary="none",
            trim=False,
            drop_axis=drop,
            new_axis=[2],
            chunks=(h_chunks, w_chunks, (width,)),
            dtype=np.float32,
            meta=np.empty((0, 0, 0), np.float32),
            align_arrays=False,
        )
    else:
        ind_stack = "nhw" if stack.ndim == 3 else "nhwc"
        pairs = [stack, ind_stack] + ([] if mask is None else [mask, "hw"])
        # `n` (and `c`) are one chunk each, so a task's block comes as a list
        # of one (per dropped index) and is taken as it is: with
        # `concatenate=True` dask would copy every block first (its
        # `concatenate3`, even of one block: a third of the chunked solve's
        # time).
        res = da.blockwise(
            (lambda b, m=None: solve_block(_single(b), m)),
            "hwk",
            *pairs,
            new_axes={"k": width},
            concatenate=False,
            dtype=np.float32,
            meta=np.empty((0, 0, 0), np.float32),
        )
    normals = res[:, :, 0:3]
    albedo = res[:, :, 3:3 + ca]
    if ca == 1:
        albedo = albedo[:, :, 0]
    solved = res[:, :, 3 + ca] > 0.5
    return normals, albedo, solved


def _single(block):
    """The one block of a blockwise argument whose dropped indices are one chunk each."""
    while isinstance(block, list):
        if len(block) != 1:
            raise AssertionError(f"expected one chunk over the merged axes, got {len(block)}")
        block = block[0]
    return block


def _overlap_solve(solve_block, depth, with_mask):
    """A map_overlap kernel: solve the padded block, cut the padding off.

    With ``boundary="none"`` there is no padding at the array's edges, so
    the cut depends on the block's place among the chunks (``block_info``).
    """

    def kernel(block, *rest, block_info=None):
        m = rest[0] if with_mask else None
        out = solve_block(block, m)
        if block_info is None:  # dask's meta probe
            return out
        info = block_info[0]
        (ir, ic), (nr, nc) = info["chunk-location"][1:3], info["num-chunks"][1:3]
        top = depth if ir > 0 else 0
        bottom = out.shape[0] - (depth if ir < nr - 1 else 0)
        left = depth if ic > 0 else 0
        right = out.shape[1] - (depth if ic < nc - 1 else 0)
        return out[top:bottom, left:right, :]

    return kernel


@dataclass
class BatchResult:
    """What :func:`process` did.

    Attributes:
        summaries: dataset path -> its ``summary.json`` (as a dict), for
            the datasets that succeeded.
        failures: dataset path -> the error message, for those that failed
            (after the retries).
    """

    summaries: Dict[str, Dict[str, Any]] = field(default_factory=dict)
    failures: Dict[str, str] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """Whether every dataset succeeded."""
        return not self.failures


def _result_names(folders: Sequence[str]) -> List[str]:
    """The CLI's result names for ``folders`` (``photoform ps A B ...``):
    each folder's name, ``-2``, ``-3`` ... for repeats, ``_`` before a name
    photoform uses itself; so two tasks never share a result folder."""
    seen: Dict[str, int] = {}
    taken = set()
    out = []
    for d in folders:
        base = Path(d).resolve().name or "dataset"
        if base.startswith(".photoform") or base == "index.html":
            base = "_" + base
        while True:
            seen[base] = seen.get(base, 0) + 1
            cand = base if seen[base] == 1 else f"{base}-{seen[base]}"
            if cand not in taken:
                taken.add(cand)
                out.append(cand)
                break
    return out


def _ps_task(dataset: str, name: str, out: str, args: Sequence[str], force: bool) -> Dict[str, Any]:
    argv = ["ps", dataset, "-o", out, "--name", name, "-q", *args]
    if force:
        argv.append("--force")
    return json.loads(_pf.ps_task(argv))


def process(
    datasets: Sequence[Union[str, os.PathLike]],
    out: Union[str, os.PathLike],
    client=None,
    *,
    args: Sequence[str] = (),
    force: bool = False,
    retries: int = 1,
    progress: bool = True,
) -> BatchResult:
    """``photoform ps`` on every dataset folder, one task per dataset.

    Each task writes ``OUT/<name>/`` with the CLI's outputs and
    ``summary.json`` (and refreshes ``OUT/index.html``), as ``photoform ps
    DATASETS... -o OUT ARGS...`` does, with the CLI's names (the folder's
    name, ``-2``, ``-3`` ... when two datasets share one); tasks on several workers share ``OUT``
    (each holds it only to check and commit its result). Paths must be
    reachable from the workers (a shared filesystem).

    Args:
        datasets: dataset folders.
        out: the output folder.
        client: a ``distributed.Client``; ``None`` uses the current client
            (``distributed.get_client()``) or, if there is none, starts a
            ``LocalCluster`` for the call (one single-threaded worker per
            core) and closes it after.
        args: more ``ps`` options, as on the command line
            (``["--method", "lobes"]``).
        force: pass ``--force``.
        retries: how many times a failed task is retried (a lost worker,
            a transient error); a dataset that still fails is reported in
            :attr:`BatchResult.failures`.
        progress: show Dask's progress bar.

    Returns:
        A :class:`BatchResult`: the summaries of the good datasets and the
        message of every failure. Nothing is raised for a failed dataset.

    Raises:
        ValueError: one dataset folder listed twice (under any spelling of
            its path; ``photoform ps`` would solve it twice, as ``scan`` and
            ``scan-2``), or ``--name`` in ``args``.
    """
    try:
        import distributed
    except ImportError as e:  # pragma: no cover
        raise ImportError("photoform.dask.process needs distributed: pip install 'photoform[dask]'") from e
    out_dir = str(Path(out))
    folders = [str(Path(d)) for d in datasets]
    if any(a == "--name" or str(a).startswith("--name=") for a in args):
        raise ValueError("process names each result itself (as `photoform ps` does): drop --name from args")
    seen: Dict[str, str] = {}
    for d in folders:
        key = os.path.realpath(d)
        if key in seen:
            raise ValueError(
                f"datasets: {d} and {seen[key]} are the same folder; a batch solves each dataset once "
                "(its result and summary under one name): list it once"
            )
        seen[key] = d
    names = _result_names(folders)
    own = None
    if client is None:
        try:
            client = distributed.get_client()
        except ValueError:
            own = distributed.Client(
                distributed.LocalCluster(
                    n_workers=os.cpu_count() or 1, threads_per_worker=1, processes=True,
                    dashboard_address=None,
                )
            )
            client = own
    try:
        futures = [
            client.submit(_ps_task, d, name, out_dir, list(args), force, key=f"photoform-ps-{i}-{name}",
                          retries=retries, pure=False)
            for i, (d, name) in enumerate(zip(folders, names))
        ]
        if progress:
            distributed.progress(futures)
        distributed.wait(futures)
        result = BatchResult()
        for d, f in zip(folders, futures):
            if f.status == "finished":
                result.summaries[d] = f.result()
            else:
                err = f.exception()
                result.failures[d] = str(err) if err is not None else f.status
        return result
    finally:
        if own is not None:
            own.close()
            own.cluster.close()
