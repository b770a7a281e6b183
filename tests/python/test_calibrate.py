"""Light calibration from spheres: rendered spheres with known lights, the
real UW chrome sphere, and the CLI writing a lights file that `ps` reads."""

import shutil
import subprocess

import numpy as np
import pytest

import photoform as pf


def random_lights(n, seed):
    rng = np.random.default_rng(seed)
    az = rng.uniform(0, 2 * np.pi, n)
    el = np.radians(rng.uniform(20, 80, n))
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)


def angles(a, b):
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    b = b / np.linalg.norm(b, axis=1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=1), -1, 1)))


def test_mirror_sphere_directions_within_a_third_of_a_degree():
    truth = random_lights(20, 4)
    images, mask = pf.render_mirror_sphere(truth, size=(300, 280), centre=(140.4, 151.7), radius=120.0)
    cal = pf.calibrate_lights(images, mask)
    err = angles(cal["directions"], truth)
    assert err.mean() < 0.3, err
    assert abs(cal["radius"] - 120.0) < 0.2
    assert np.allclose(cal["centre"], (140.4, 151.7), atol=0.1)
    # The naive answer (the sphere normal at the highlight) is far off.
    cx, cy = cal["centre"]
    nx = (cal["highlights"][:, 0] - cx) / cal["radius"]
    ny = (cy - cal["highlights"][:, 1]) / cal["radius"]
    naive = np.stack([nx, ny, np.sqrt(1 - nx**2 - ny**2)], axis=1)
    assert angles(naive, truth).mean() > 5


def test_matte_sphere_intensities_within_one_percent():
    truth = random_lights(20, 8)
    e = np.random.default_rng(1).uniform(0.5, 1.5, 20)
    scene = pf.render("sphere", lights=truth, intensities=e, size=200, albedo=0.7)
    est = pf.matte_intensities(scene.images, scene.mask, truth)
    assert est.shape == (20, 3)
    np.testing.assert_allclose(est[:, 0], e / e.mean(), rtol=0.01)
    with pytest.raises(pf.ParameterError, match="sphere"):
        pf.matte_intensities(scene.images, scene.mask, truth, shape="cube")
    bad = truth.copy()
    bad[3] = np.nan
    with pytest.raises(pf.LightsError, match="light 4 "):  # numbered from 1
        pf.matte_intensities(scene.images, scene.mask, bad)
    bad[3] = 0.0
    with pytest.raises(pf.LightsError):
        pf.matte_intensities(scene.images, scene.mask, bad)
    # Each light is fitted on its own: two lights are enough, and the
    # directions' lengths do not matter.
    two = pf.matte_intensities(scene.images[:2], scene.mask, truth[:2])
    long = pf.matte_intensities(scene.images[:2], scene.mask, truth[:2] * np.array([[3.0], [0.5]]))
    np.testing.assert_allclose(two, long, rtol=1e-9)


def test_bad_spheres_are_clear_errors():
    images, mask = pf.render_mirror_sphere(random_lights(4, 2))
    with pytest.raises(pf.ParameterError, match="outline"):
        pf.calibrate_lights(images, np.zeros_like(mask))
    flat = images.copy()
    flat[1] = 0.2
    with pytest.raises(pf.ParameterError, match="sphere image 1"):
        pf.calibrate_lights(flat, mask)
    with pytest.raises(pf.ShapeError):
        pf.calibrate_lights(images, mask[:10, :10])


def test_uw_chrome_sphere_calibrates_and_the_objects_solve(data, cli, tmp_path):
    uw = data / "uw-psm"
    lights = tmp_path / "lights.txt"
    r = subprocess.run([cli, "calibrate", uw / "chrome", "-o", lights, "-q"], check=True, capture_output=True)
    assert r.stdout == b"", "--quiet prints nothing"
    text = lights.read_text()
    rows = [l.split("#")[0].split() for l in text.splitlines() if l.split("#")[0].strip()]
    assert [r[0] for r in rows] == [f"chrome.{k}.tga" for k in range(12)]
    d = np.array([[float(v) for v in r[1:4]] for r in rows])
    # Every light in front, above the horizon, and the Python call agrees.
    assert (d[:, 2] > 0.5).all()
    ds = pf.load_dataset(uw / "cat", lights=lights)
    assert ds.images.shape[0] == 12 and ds.mask is not None
    np.testing.assert_allclose(ds.lights, d / np.linalg.norm(d, axis=1, keepdims=True), atol=1e-5)
    # Pictures of every sphere image.
    assert len(list((tmp_path / "lights-calibration").glob("chrome.*.png"))) == 12
    # The objects solve with the calibrated lights, and the normals face the camera.
    out = tmp_path / "out"
    subprocess.run([cli, "ps", uw / "cat", uw / "owl", "--lights", lights, "-o", out, "-q"], check=True)
    for obj in ("cat", "owl"):
        assert (out / obj / "normals.png").is_file()
    nm = pf.photometric_stereo(ds.images, ds.lights, mask=ds.mask)
    assert nm.pixels_solved > 30000
    assert np.nanmedian(nm.normals[..., 2]) > 0.6
    # A second run refuses to overwrite the file without --force.
    r = subprocess.run([cli, "calibrate", uw / "chrome", "-o", lights, "-q"], capture_output=True, text=True)
    assert r.returncode == 2 and "--force" in r.stderr
    # Two sphere images are too few lights: the run fails and leaves nothing.
    two = tmp_path / "two"
    two.mkdir()
    for f in ["chrome.0.tga", "chrome.1.tga", "chrome.mask.tga"]:
        shutil.copy(uw / "chrome" / f, two / f)
    r = subprocess.run([cli, "calibrate", two, "-o", tmp_path / "few.txt"], capture_output=True, text=True)
    assert r.returncode == 2 and "at least 3 lights" in r.stderr, r.stderr
    assert not (tmp_path / "few.txt").exists() and not (tmp_path / "few-calibration").exists()
    # The lights file and the pictures at one path: refused before any work.
    r = subprocess.run([cli, "calibrate", uw / "chrome", "-o", tmp_path / "p", "--pictures", tmp_path / "p"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "same place" in r.stderr, r.stderr
    assert not (tmp_path / "p").exists()


def test_estimated_intensities_match_the_rendered_ones():
    truth = random_lights(16, 12)
    e = np.random.default_rng(3).uniform(0.5, 1.5, 16)
    scene = pf.render("bumps", lights=truth, intensities=e, size=80, cast_shadows=True)
    est = pf.estimate_intensities(scene.images, truth)
    np.testing.assert_allclose(est[:, 0], e / e.mean(), rtol=0.005)
    a = pf.photometric_stereo(scene.images, truth, intensities=est[:, 0], mask=scene.mask)
    b = pf.photometric_stereo(scene.images, truth, intensities=e, mask=scene.mask)
    np.testing.assert_allclose(a.normals, b.normals, atol=1e-3, equal_nan=True)
    with pytest.raises(pf.ShapeError):
        pf.estimate_intensities(scene.images, truth[:5])


def test_auto_mask_matches_the_rendered_object():
    scene = pf.render("sphere", n_lights=8, size=100)
    mask, level = pf.auto_mask(scene.images)
    assert mask.shape == scene.mask.shape and level > 0
    assert (mask != scene.mask).mean() < 0.01
    with pytest.raises(pf.ParameterError, match="black"):
        pf.auto_mask(np.zeros((3, 8, 8), np.float32))


def test_spread_lights_cover_the_directions():
    rng = np.random.default_rng(0)
    d = rng.normal(size=(60, 3))
    d[:, 2] = np.abs(d[:, 2]) + 0.3
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    idx = pf.spread_lights(d, 12)
    assert len(set(idx)) == 12 and idx == pf.spread_lights(d, 12)
    # Spread: the chosen lights are farther apart than a random dozen.
    def min_angle(s):
        c = d[s] @ d[s].T
        np.fill_diagonal(c, -1)
        return np.degrees(np.arccos(c.max()))
    assert min_angle(idx) > min_angle(list(range(12)))
    with pytest.raises(pf.LightsError):
        pf.spread_lights(d, 2)
    with pytest.raises(pf.LightsError):
        pf.spread_lights(d, 61)


def test_spread_45_of_monkey_close_to_all_121(data):
    ds = pf.load_dataset(data / "cv1" / "MonkeyGray")
    idx = pf.spread_lights(ds.lights, 45)
    full = pf.photometric_stereo(ds.images, ds.lights)
    sub = pf.photometric_stereo(ds.images[idx], ds.lights[idx])
    both = full.mask & sub.mask
    cos = np.clip(np.sum(full.normals[both] * sub.normals[both], axis=1), -1, 1)
    ang = np.degrees(np.arccos(cos))
    rel = np.abs(sub.albedo[both] / full.albedo[both] - 1)
    print(f"MonkeyGray --spread 45 vs 121: normals mean {ang.mean():.3f} deg, median "
          f"{np.median(ang):.3f}, albedo mean relative {rel.mean():.4f}, median {np.median(rel):.4f}")
    assert np.median(ang) < 2.0 and np.median(rel) < 0.05


def test_index_html_links_only_existing_files_and_is_well_formed(cli, tmp_path):
    from html.parser import HTMLParser

    data = tmp_path / "scene"
    subprocess.run([cli, "render", "--size", "40x32", "--lights", "8", "-o", data], check=True)
    out = tmp_path / "out"
    subprocess.run([cli, "ps", data, "-o", out, "-q"], check=True)
    assert (out / "scene" / "overview.png").is_file()

    class Check(HTMLParser):
        VOID = {"meta", "img", "br", "link", "hr", "input"}

        def __init__(self):
            super().__init__()
            self.stack, self.refs, self.errors, self.scripts = [], [], [], 0

        def handle_starttag(self, tag, attrs):
            self.scripts += tag == "script"
            for k, v in attrs:
                if k in ("src", "href") and not v.startswith("#"):
                    self.refs.append(v)
            if tag not in self.VOID:
                self.stack.append(tag)

        def handle_endtag(self, tag):
            if not self.stack or self.stack.pop() != tag:
                self.errors.append(tag)

    text = (out / "index.html").read_text()
    assert text.startswith("<!DOCTYPE html>")
    c = Check()
    c.feed(text)
    assert not c.errors and not c.stack, (c.errors, c.stack)
    assert c.scripts == 0
    assert "scene/overview.png" in c.refs and "scene/summary.json" in c.refs
    from urllib.parse import unquote
    for r in c.refs:
        assert "://" not in r, r
        assert (out / unquote(r)).is_file(), r
