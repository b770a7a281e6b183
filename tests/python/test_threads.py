"""Worker threads: set_num_threads, PHOTOFORM_NUM_THREADS, concurrent calls."""

import os
import subprocess
import sys
import threading

import numpy as np
import pytest

import photoform as pf


@pytest.fixture
def restore_threads():
    yield
    pf.set_num_threads(None)


def test_set_num_threads_changes_the_pool(restore_threads):
    default = pf.get_num_threads()
    assert default >= 1
    pf.set_num_threads(1)
    assert pf.get_num_threads() == 1
    pf.set_num_threads(3)
    assert pf.get_num_threads() == 3
    pf.set_num_threads(None)
    assert pf.get_num_threads() == default


@pytest.mark.parametrize("bad", [0, -1, 1025, 5000])
def test_set_num_threads_refuses_bad_counts(bad, restore_threads):
    with pytest.raises(pf.ParameterError, match="thread|n"):
        pf.set_num_threads(bad)


def test_set_num_threads_refuses_non_integers(restore_threads):
    with pytest.raises(TypeError):
        pf.set_num_threads(2.5)


def test_results_do_not_depend_on_the_thread_count(restore_threads):
    scene = pf.render("bumps", size=(64, 80), n_lights=12, elevation=50.0)
    pf.set_num_threads(1)
    one = pf.photometric_stereo(scene.images, scene.lights, method="cauchy")
    pf.set_num_threads(2)
    two = pf.photometric_stereo(scene.images, scene.lights, method="cauchy")
    np.testing.assert_array_equal(one.normals, two.normals)
    np.testing.assert_array_equal(one.albedo, two.albedo)


def test_environment_variable_sets_the_count_at_import():
    code = "import photoform as pf; print(pf.get_num_threads())"
    env = dict(os.environ, PHOTOFORM_NUM_THREADS="3")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "3"


def test_bad_environment_variable_is_a_clear_import_error():
    code = "import photoform"
    env = dict(os.environ, PHOTOFORM_NUM_THREADS="many")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode != 0
    assert "PHOTOFORM_NUM_THREADS" in out.stderr and "many" in out.stderr


@pytest.mark.parametrize("method", ["least-squares", "shadow-trick", "lobes"])
def test_concurrent_calls_equal_sequential_ones(method):
    scenes = [pf.render("bumps", size=(48, 64), n_lights=16, elevation=40.0 + 5 * i) for i in range(4)]
    alone = [pf.photometric_stereo(s.images, s.lights, method=method) for s in scenes]
    results = [None] * 4

    def work(i):
        results[i] = pf.photometric_stereo(scenes[i].images, scenes[i].lights, method=method)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for a, b in zip(alone, results):
        np.testing.assert_array_equal(a.normals, b.normals)
        np.testing.assert_array_equal(a.residual, b.residual)
