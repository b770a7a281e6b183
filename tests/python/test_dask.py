"""photoform.dask: chunked solves equal the in-memory call; batches on a LocalCluster."""

import importlib
import json
import os
import shutil
import subprocess

import numpy as np
import pytest

import photoform as pf


def _need(module):
    # CI installs the extra (requirements-test.txt): there a missing module fails.
    if os.environ.get("CI"):
        return importlib.import_module(module)
    return pytest.importorskip(module)


da = _need("dask.array")
dask = _need("dask")
pfd = importlib.import_module("photoform.dask")


@pytest.fixture(scope="module")
def scene():
    return pf.render("bumps", size=(90, 110), n_lights=20, elevation=45.0, albedo="checker")


@pytest.mark.parametrize("method, options", [
    ("least-squares", {}), ("shadow-trick", {}), ("cauchy", {}),
    # Chunked lobes run without the profile pass; the neighbour pass reads
    # the overlap.
    ("lobes", {"lobe_profile": 0}), ("lobes", {"lobe_profile": 0, "lobe_propagate": 1}),
])
def test_chunked_solve_equals_the_in_memory_one(scene, method, options):
    whole = pf.photometric_stereo(scene.images, scene.lights, mask=scene.mask, method=method, **options)
    stack = da.from_array(scene.images, chunks=(7, 32, 40))
    mask = da.from_array(scene.mask, chunks=(45, 55))
    given = {k: v for k, v in options.items() if k != "lobe_profile"}
    n, a, m = pfd.photometric_stereo(stack, scene.lights, mask=mask, method=method, **given)
    assert n.shape == (90, 110, 3) and a.shape == (90, 110) and m.shape == (90, 110)
    assert n.chunks[:2] == stack.chunks[1:3]
    n, a, m = dask.compute(n, a, m, scheduler="threads")
    np.testing.assert_array_equal(n, whole.normals)
    np.testing.assert_array_equal(a, whole.albedo)
    np.testing.assert_array_equal(m, whole.mask)


def test_chunked_colour_per_channel_and_uint16(scene):
    colour = np.stack([scene.images * f for f in (1.0, 0.8, 0.6)], axis=-1)
    u16 = np.round(np.clip(colour, 0, 1) * 65535).astype(np.uint16)
    whole = pf.photometric_stereo(u16, scene.lights, colour="per-channel")
    n, a, m = pfd.photometric_stereo(da.from_array(u16, chunks=(20, 30, 60, 1)), scene.lights,
                                     colour="per-channel")
    assert a.shape == (90, 110, 3)
    n, a, m = dask.compute(n, a, m)
    np.testing.assert_array_equal(n, whole.normals)
    np.testing.assert_array_equal(a, whole.albedo)


def test_aliases_are_the_methods_and_colour_modes_they_name(scene):
    # "rgb" is per-channel (three albedo channels), "rpca" is low-rank
    # (refused), "non-lambertian" is lobes (without the profile pass, and
    # with the overlap its neighbour pass needs).
    colour = np.stack([scene.images * f for f in (1.0, 0.8, 0.6)], axis=-1)
    whole = pf.photometric_stereo(colour, scene.lights, colour="rgb")
    n, a, m = dask.compute(*pfd.photometric_stereo(da.from_array(colour, chunks=(20, 45, 55, 3)),
                                                   scene.lights, colour="rgb"))
    assert a.shape == (90, 110, 3)
    np.testing.assert_array_equal(a, whole.albedo)
    np.testing.assert_array_equal(m, whole.mask)
    stack = da.from_array(scene.images, chunks=(7, 32, 40))
    for alias in ("rpca", "wu"):
        with pytest.raises(ValueError, match="low-rank"):
            pfd.photometric_stereo(stack, scene.lights, method=alias)
    with pytest.raises(ValueError, match="lobe_profile"):
        pfd.photometric_stereo(stack, scene.lights, method="non-lambertian", lobe_profile=1)
    # None is the default, as in the in-memory call: here no profile pass.
    none = dask.compute(*pfd.photometric_stereo(stack, scene.lights, method="lobes", lobe_profile=None,
                                                lobe_propagate=None))
    zero = dask.compute(*pfd.photometric_stereo(stack, scene.lights, method="lobes", lobe_profile=0))
    np.testing.assert_array_equal(none[0], zero[0])
    whole = pf.photometric_stereo(scene.images, scene.lights, method="lobes", lobe_profile=0,
                                  lobe_propagate=1)
    n, a, m = dask.compute(*pfd.photometric_stereo(stack, scene.lights, method="non-lambertian",
                                                   lobe_propagate=1))
    np.testing.assert_array_equal(n, whole.normals)


def test_zarr_store_is_read_lazily(scene, tmp_path):
    zarr = _need("zarr")
    z = zarr.open(str(tmp_path / "stack.zarr"), mode="w", shape=scene.images.shape,
                  chunks=(20, 30, 55), dtype="f4")
    z[:] = scene.images
    stack = da.from_zarr(str(tmp_path / "stack.zarr"))
    n, _, _ = pfd.photometric_stereo(stack, scene.lights)
    whole = pf.photometric_stereo(scene.images, scene.lights)
    np.testing.assert_array_equal(n.compute(), whole.normals)


def test_refusals(scene):
    stack = da.from_array(scene.images, chunks=(20, 45, 55))
    with pytest.raises(ValueError, match="low-rank"):
        pfd.photometric_stereo(stack, scene.lights, method="low-rank")
    with pytest.raises(ValueError, match="lobe_profile"):
        pfd.photometric_stereo(stack, scene.lights, method="lobes", lobe_profile=2)
    with pytest.raises(ValueError, match="lights"):
        pfd.photometric_stereo(stack, scene.lights[:5])
    with pytest.raises(pf.ParameterError):
        pfd.photometric_stereo(stack, scene.lights, method="no-such-method")


def test_process_on_a_local_cluster(cli, tmp_path):
    distributed = _need("distributed")
    base = tmp_path / "base"
    subprocess.run([str(cli), "render", "-o", str(base), "--shape", "bumps", "--size", "64", "--lights", "8",
                    "-q"], check=True)
    datasets = []
    for i in range(20):
        d = tmp_path / "in" / f"scene{i:02d}"
        shutil.copytree(base, d)
        datasets.append(d)
    bad = sorted(datasets[7].glob("*.png"))[1]
    bad.write_bytes(b"not a png at all")
    out = tmp_path / "out"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        result = pfd.process(datasets, out, client, args=["--method", "cauchy"], retries=1, progress=False)
    assert not result.ok
    assert list(result.failures) == [str(datasets[7])]
    assert bad.name in result.failures[str(datasets[7])]
    assert len(result.summaries) == 19
    # The sequential CLI on one good dataset writes the same files and numbers.
    ref = tmp_path / "ref"
    subprocess.run([str(cli), "ps", str(datasets[3]), "-o", str(ref), "-q", "--method", "cauchy"], check=True)
    mine = out / "scene03"
    assert sorted(p.name for p in mine.iterdir()) == sorted(p.name for p in (ref / "scene03").iterdir())
    a = json.loads((mine / "summary.json").read_text())
    b = json.loads((ref / "scene03" / "summary.json").read_text())
    for key in ("pixels_solved", "angular_error_deg", "integrability_outliers", "method"):
        assert a[key] == b[key], key
    assert (mine / "normals.exr").read_bytes() == (ref / "scene03" / "normals.exr").read_bytes()
    assert (out / "index.html").is_file()
    assert not (out / "scene07").exists()
    assert sorted(p.name for p in out.iterdir() if not p.name.startswith(".")) == sorted(
        [f"scene{i:02d}" for i in range(20) if i != 7] + ["index.html"])


def test_process_names_results_as_the_cli_does(cli, tmp_path):
    distributed = _need("distributed")
    base = tmp_path / "base"
    subprocess.run([str(cli), "render", "-o", str(base), "--size", "32", "--lights", "6", "-q"], check=True)
    # Two datasets of one name, and one named like the gallery.
    datasets = [tmp_path / "a" / "scan", tmp_path / "b" / "scan", tmp_path / "c" / "index.html"]
    for d in datasets:
        shutil.copytree(base, d)
    out = tmp_path / "out"
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        result = pfd.process(datasets, out, client, progress=False)
        assert result.ok, result.failures
        with pytest.raises(ValueError, match="--name"):
            pfd.process(datasets, out, client, args=["--name", "x"], progress=False)
        # One folder twice (also through another spelling of its path): its
        # two results would share one key of the summaries.
        twice = [datasets[0], tmp_path / "a" / ".." / "a" / "scan"]
        with pytest.raises(ValueError, match="same folder"):
            pfd.process(twice, tmp_path / "twice", client, progress=False)
        assert not (tmp_path / "twice").exists()
    ref = tmp_path / "ref"
    subprocess.run([str(cli), "ps", *map(str, datasets), "-o", str(ref), "-q"], check=True)
    names = sorted(p.name for p in out.iterdir() if not p.name.startswith("."))
    assert names == sorted(p.name for p in ref.iterdir() if not p.name.startswith("."))
    assert names == ["_index.html", "index.html", "scan", "scan-2"]
    for n in ["scan", "scan-2", "_index.html"]:
        assert (out / n / "normals.exr").read_bytes() == (ref / n / "normals.exr").read_bytes()
