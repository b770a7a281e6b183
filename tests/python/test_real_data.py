"""Python on the shared real data gives the same numbers as the CLI and the Rust tests."""

import json
import subprocess

import numpy as np

import photoform as pf


def test_diligent_ball_score_equals_the_cli(data, cli, tmp_path):
    ds = pf.load_dataset(data / "diligent" / "ballPNG")
    assert ds.layout == "diligent" and ds.bits == 16
    assert ds.images.shape == (96, 512, 612, 3) and ds.images.dtype == np.float32
    assert ds.intensities.shape == (96, 3) and ds.mask.sum() == 15791
    np.testing.assert_allclose(np.linalg.norm(ds.lights, axis=1), 1.0, atol=1e-6)
    # The official recipe clips the grey at 1: the CLI's DiLiGenT default.
    out = pf.photometric_stereo(ds.images, ds.lights, mask=ds.mask, intensities=ds.intensities, clip=1.0)
    stats = pf.error_stats(pf.angular_error(out.normals, ds.normals_gt, ds.mask))
    assert abs(stats["mean"] - 4.10) < 0.01
    plain = pf.photometric_stereo(ds.images, ds.lights, mask=ds.mask, intensities=ds.intensities)
    assert pf.error_stats(pf.angular_error(plain.normals, ds.normals_gt, ds.mask))["mean"] > 4.12
    subprocess.run([str(cli), "ps", str(data / "diligent" / "ballPNG"), "-o", str(tmp_path), "-q"], check=True)
    summary = json.loads((tmp_path / "ballPNG" / "summary.json").read_text())
    assert summary["angular_error_deg"]["mean"] == stats["mean"]
    assert summary["angular_error_deg"]["median"] == stats["median"]
    assert summary["pixels_solved"] == out.pixels_solved


def test_exercise_and_yale_load(data):
    s = pf.load_dataset(data / "cv1" / "SphereGray5")
    assert s.layout == "exercise" and s.images.shape == (5, 512, 512)
    i = s.names.index("Sphere_1.0_-1.0.png")
    np.testing.assert_allclose(s.lights[i], np.array([1.0, -1.0, 0.5]) / 1.5, atol=1e-6)
    z = pf.load_dataset(data / "cv1" / "SphereGray5", light_z=1.25, srgb=True)
    assert z.lights[i, 2] > s.lights[i, 2] and z.images.max() <= 1.0
    y = pf.load_dataset(data / "cv1" / "yaleB02")
    assert y.layout == "yale" and y.images.shape == (64, 192, 168) and y.images.min() >= 0.0
    assert y.mask is None and y.normals_gt is None and y.intensities is None
