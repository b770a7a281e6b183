"""The bad-input catalogue of the Python module: wrong dtypes and shapes,
NaN and infinity, options out of their domain, huge requests, corrupt and
lying files, decompression bombs. Every case raises the documented
exception class with a message naming the argument or file, or gives a
correct result: never a crash of the interpreter, an OverflowError, or an
allocation of more memory than the limit. The CLI half is
``tests/bad_inputs.rs``.
"""

from __future__ import annotations

import os
import struct
import subprocess
import sys
import textwrap
import zlib
from pathlib import Path

import numpy as np
import pytest

import photoform as pf

IMAGES = np.random.default_rng(0).random((4, 6, 5), dtype=np.float32)
LIGHTS = np.array([[0, 0, 1], [0.5, 0, 1], [0, 0.5, 1], [-0.4, -0.3, 1]], dtype=np.float64)
RGB = np.random.default_rng(1).random((6, 5, 3), dtype=np.float32) * 0.8 + 0.1
NORMALS = np.dstack([np.zeros((6, 5)), np.zeros((6, 5)), np.ones((6, 5))]).astype(np.float32)


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def lying_png(w: int, h: int) -> bytes:
    """A PNG whose header claims w x h (RGBA16) over a few bytes of data."""
    ihdr = struct.pack(">IIBBBBB", w, h, 16, 6, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + _png_chunk(b"IHDR", ihdr)
        + _png_chunk(b"IDAT", zlib.compress(b"\0" * 1024))
        + _png_chunk(b"IEND", b"")
    )


def zero_png(w: int, h: int) -> bytes:
    """A real 8-bit grey PNG of zeros: a few KB that inflate to w * h bytes."""
    z = zlib.compressobj(9)
    row = b"\0" * (w + 1)
    data = b"".join(z.compress(row) for _ in range(h)) + z.flush()
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", ihdr) + _png_chunk(b"IDAT", data) + _png_chunk(b"IEND", b"")


def dataset(d: Path, first: bytes | None = None) -> Path:
    """A generic dataset of three 8x6 grey PNGs, the first replaced by `first`."""
    d.mkdir(parents=True, exist_ok=True)
    scene = pf.render(size=(6, 8), n_lights=3, bits=16)
    import cv2

    for k in range(3):
        img = (scene.images[k] * 65535).round().astype(np.uint16)
        cv2.imwrite(str(d / f"{k}.png"), img)
    lines = "".join(f"{k}.png {l[0]} {l[1]} {l[2]}\n" for k, l in enumerate(scene.lights[:3]))
    (d / "lights.txt").write_text(lines)
    if first is not None:
        (d / "0.png").write_bytes(first)
    return d


# ---- photometric_stereo ------------------------------------------------------

SOLVE_CASES = [
    ("complex images", dict(images=IMAGES.astype(np.complex64)), pf.DTypeError, "images"),
    ("int32 images", dict(images=(IMAGES * 100).astype(np.int32)), pf.DTypeError, "int32"),
    ("string images", dict(images=np.array([["a"]])), pf.DTypeError, "images"),
    ("object images", dict(images=np.array([None, 1], dtype=object)), pf.DTypeError, "images"),
    ("2-D images", dict(images=IMAGES[0]), pf.ShapeError, "images"),
    ("5-D images", dict(images=IMAGES[None, ..., None, None]), pf.ShapeError, "images"),
    ("two channels", dict(images=np.stack([IMAGES, IMAGES], -1)), pf.ShapeError, "images"),
    ("no images", dict(images=IMAGES[:0], lights=LIGHTS[:0]), pf.PhotoformError, "lights"),
    ("empty image", dict(images=IMAGES[:, :0]), pf.ShapeError, "images"),
    ("lights (n, 2)", dict(lights=LIGHTS[:, :2]), pf.ShapeError, "lights"),
    ("lights count", dict(lights=LIGHTS[:3]), pf.ShapeError, "lights"),
    ("NaN light", dict(lights=np.where(np.eye(4, 3) > 0, np.nan, LIGHTS)), pf.LightsError, "finite"),
    ("infinite light", dict(lights=np.where(np.eye(4, 3) > 0, np.inf, LIGHTS)), pf.LightsError, "finite"),
    ("zero light", dict(lights=LIGHTS * [[0], [1], [1], [1]]), pf.LightsError, "zero"),
    ("coplanar lights", dict(lights=np.array([[1.0, 0, 1], [0, 1, 1], [1, 1, 2], [2, 1, 3]])), pf.LightsError, "coplanar"),
    ("negative shadow_threshold", dict(shadow_threshold=-1.0), pf.ParameterError, "shadow_threshold"),
    ("NaN shadow_threshold", dict(shadow_threshold=float("nan")), pf.ParameterError, "shadow_threshold"),
    ("zero saturation", dict(saturation=0.0), pf.ParameterError, "saturation"),
    ("saturation below threshold", dict(shadow_threshold=0.5, saturation=0.4), pf.ParameterError, "saturation"),
    ("unknown method", dict(method="magic"), pf.ParameterError, "method"),
    ("unknown colour mode", dict(colour="cmyk"), pf.ParameterError, "colour"),
    ("mask of the wrong shape", dict(mask=np.ones((5, 6), bool)), pf.ShapeError, "mask"),
    ("intensities of the wrong length", dict(intensities=np.ones(3)), pf.LightsError, "3 intensities for 4 lights"),
    ("negative intensity", dict(intensities=np.array([1.0, -1, 1, 1])), pf.LightsError, "intensity"),
]


@pytest.mark.parametrize("name,kwargs,error,word", SOLVE_CASES, ids=[c[0] for c in SOLVE_CASES])
def test_photometric_stereo_refuses(name: str, kwargs: dict, error: type, word: str) -> None:
    args = dict(images=IMAGES, lights=LIGHTS)
    args.update(kwargs)
    images, lights = args.pop("images"), args.pop("lights")
    with pytest.raises(error, match=word):
        pf.photometric_stereo(images, lights, **args)


def test_nan_and_inf_pixels_are_unsolved_not_errors() -> None:
    img = IMAGES.copy()
    img[:, 0, 0] = np.nan
    img[:, 1, 1] = np.inf
    r = pf.photometric_stereo(img, LIGHTS)
    assert not r.mask[0, 0] and not r.mask[1, 1]
    assert r.pixels_solved == 6 * 5 - 2
    assert np.isnan(r.normals[0, 0]).all()
    black = pf.photometric_stereo(np.zeros_like(IMAGES), LIGHTS, method="threshold")
    assert black.pixels_solved == 0 and np.isnan(black.albedo).all()


# ---- render and other integer arguments ---------------------------------------

RENDER_CASES = [
    ("negative size", dict(size=-1), pf.ParameterError, "size: -1 must be >= 0"),
    ("huge size", dict(size=10**30), pf.ParameterError, "size"),
    ("zero size", dict(size=0), pf.ParameterError, "size"),
    ("size over 65535", dict(size=(100_000, 10)), pf.TooLargeError, "65535"),
    ("a 30000 x 30000 render", dict(size=(30_000, 30_000), n_lights=40), pf.TooLargeError, "memory limit"),
    ("negative n_lights", dict(n_lights=-1), pf.ParameterError, "n_lights: -1"),
    ("10^9 lights", dict(n_lights=10**9), pf.TooLargeError, "n_lights"),
    ("float n_lights", dict(n_lights=1.5), TypeError, "n_lights"),
    ("float size", dict(size=2.5), TypeError, "size"),
    ("string size", dict(size="big"), TypeError, "size"),
    ("float in a size pair", dict(size=(16, 2.5)), TypeError, "size"),
    ("bool n_lights", dict(n_lights=True), TypeError, "n_lights"),
    ("bits 12", dict(bits=12), pf.ParameterError, "bits"),
    ("bits -8", dict(bits=-8), pf.ParameterError, "bits"),
    ("bits 300", dict(bits=300), pf.ParameterError, "bits"),
    ("negative seed", dict(seed=-1), pf.ParameterError, "seed"),
    ("seed 2**64", dict(seed=2**64), pf.ParameterError, "seed"),
    ("NaN noise", dict(noise=float("nan")), pf.ParameterError, "noise"),
    ("zero elevation", dict(elevation=0.0), pf.ParameterError, "elevation"),
    ("unknown shape", dict(shape="teapot"), pf.ParameterError, "teapot"),
    ("unknown albedo", dict(albedo="plaid"), pf.ParameterError, "albedo"),
]


@pytest.mark.parametrize("name,kwargs,error,word", RENDER_CASES, ids=[c[0] for c in RENDER_CASES])
def test_render_refuses(name: str, kwargs: dict, error: type, word: str) -> None:
    shape = kwargs.pop("shape", "sphere")
    with pytest.raises(error, match=word):
        pf.render(shape, **kwargs)


def test_dtype_error_is_a_type_error() -> None:
    assert issubclass(pf.DTypeError, TypeError) and issubclass(pf.DTypeError, pf.PhotoformError)
    with pytest.raises(TypeError, match="images"):
        pf.photometric_stereo(IMAGES.astype(np.complex64), LIGHTS)
    assert "DTypeError" in pf.__all__ and pf.__all__ == sorted(pf.__all__)


def test_too_large_is_a_memory_error_and_a_photoform_error() -> None:
    with pytest.raises(MemoryError):
        pf.render(size=(30_000, 30_000), n_lights=40)
    assert issubclass(pf.TooLargeError, pf.PhotoformError)
    assert issubclass(pf.TooLargeError, MemoryError)


@pytest.mark.parametrize("call", [
    lambda huge: pf.integrate(huge((100_000, 100_000, 3))),
    lambda huge: pf.photometric_stereo(IMAGES, huge((3_000_000_000, 3))),
    lambda huge: pf.convert(huge((100_000, 100_000, 3)), "hsv"),
    lambda huge: pf.estimate_illuminant(huge((100_000, 100_000, 3))),
], ids=["integrate", "photometric_stereo lights", "convert", "estimate_illuminant"])
def test_a_broadcast_view_larger_than_memory_is_refused_before_any_copy(call) -> None:
    # A read-only broadcast view of a few bytes that stands for 120 GB or
    # more: refused with TooLargeError (a MemoryError), not an abort.
    def huge(shape):
        return np.broadcast_to(np.float64(0.5), shape)
    with pytest.raises(pf.TooLargeError, match="memory limit"):
        call(huge)


@pytest.mark.parametrize("call", [
    lambda: pf.spread_lights(np.eye(3), -1),
    lambda: pf.spread_lights(np.eye(3), 2**70),
    lambda: pf.render_mirror_sphere(np.eye(3), size=(-1, 5)),
    lambda: pf.render_mirror_sphere(np.eye(3), supersample=-1),
    lambda: pf.render_mirror_sphere(np.eye(3), supersample=2**70),
    lambda: pf.render_mirror_sphere(np.eye(3), supersample=17),
    lambda: pf.render_mirror_sphere(np.eye(3), brightness=float("nan")),
    lambda: pf.render_mirror_sphere(np.eye(3), ambient=-1.0),
    lambda: pf.render_mirror_sphere(np.eye(3), centre=(float("nan"), 3.0)),
    lambda: pf.render(size=16, elevation=90.0),
    lambda: pf.lmse(np.ones((30, 30, 3)), np.ones((30, 30, 3)), step=0),
], ids=["spread -1", "spread 2**70", "mirror size", "mirror supersample", "mirror supersample 2**70",
        "mirror supersample 17", "mirror brightness nan", "mirror ambient -1", "mirror centre nan",
        "render elevation 90", "lmse step 0"])
def test_negative_or_huge_counts_are_parameter_errors(call) -> None:
    with pytest.raises(pf.ParameterError):
        call()


def test_numpy_integers_are_counts_and_bools_are_not() -> None:
    lights = pf.render("sphere", n_lights=8, size=16).lights
    assert len(pf.spread_lights(lights, np.int64(4))) == 4
    images, mask = pf.render_mirror_sphere(np.eye(3), size=(np.int32(40), 48), radius=15.0)
    assert images.shape == (3, 40, 48)
    assert pf.render("sphere", n_lights=4, size=np.int64(12)).images.shape == (5, 12, 12)
    # Seeds are u64: the top of the range is a seed like any other.
    top = pf.render("sphere", n_lights=4, size=8, noise=0.01, seed=2**64 - 1).images
    np.testing.assert_array_equal(top, pf.render("sphere", n_lights=4, size=8, noise=0.01,
                                                 seed=np.uint64(2**64 - 1)).images)
    with pytest.raises(TypeError):
        pf.spread_lights(lights, True)
    with pytest.raises(TypeError):
        pf.spread_lights(lights, np.bool_(True))


@pytest.mark.parametrize("kwargs", [dict(window=-1), dict(step=-5), dict(window=10**40)])
def test_lmse_integer_arguments(kwargs: dict) -> None:
    a = np.ones((30, 30), np.float32)
    with pytest.raises(pf.ParameterError):
        pf.lmse(a, a, **kwargs)


# ---- constancy ----------------------------------------------------------------

CONSTANCY_CASES = [
    ("p below 1", dict(method="shades-of-grey", p=0.5), pf.ParameterError, "p"),
    ("NaN p", dict(method="shades-of-grey", p=float("nan")), pf.ParameterError, "p"),
    ("negative sigma", dict(method="grey-edge-1", sigma=-1.0), pf.ParameterError, "sigma"),
    ("percentile 0", dict(method="white-patch", percentile=0.0), pf.ParameterError, "percentile"),
    ("percentile 101", dict(method="white-patch", percentile=101.0), pf.ParameterError, "percentile"),
    ("unknown method", dict(method="grey-universe"), pf.ParameterError, "method"),
]


@pytest.mark.parametrize("name,kwargs,error,word", CONSTANCY_CASES, ids=[c[0] for c in CONSTANCY_CASES])
def test_estimate_illuminant_refuses(name: str, kwargs: dict, error: type, word: str) -> None:
    with pytest.raises(error, match=word):
        pf.estimate_illuminant(RGB, **kwargs)


def test_estimate_illuminant_bad_images() -> None:
    with pytest.raises(pf.PhotoformError, match="no usable pixel"):
        pf.estimate_illuminant(np.zeros((4, 4, 3), np.float32))
    with pytest.raises(pf.ShapeError, match="image"):
        pf.estimate_illuminant(np.zeros((4, 4, 4), np.float32))
    with pytest.raises(pf.DTypeError, match="image"):
        pf.estimate_illuminant(np.zeros((4, 4, 3), np.int64))
    # NaN pixels are excluded, not propagated.
    img = RGB.copy()
    img[0, 0] = np.nan
    e = pf.estimate_illuminant(img)
    assert np.isfinite(e).all()


@pytest.mark.parametrize("p", [1000.0, 50.0, 2.5])
def test_shades_of_grey_any_p_and_dim_images(p: float) -> None:
    light = np.array([0.9, 0.6, 0.3])
    img = (RGB * light).astype(np.float32)
    wp = pf.estimate_illuminant(img, "white-patch")
    e = pf.estimate_illuminant(img, "shades-of-grey", p=p)
    dim = pf.estimate_illuminant(img / 300, "shades-of-grey", p=p)
    assert pf.recovery_error(e, dim) < 1e-3
    if p == 1000.0:
        assert pf.recovery_error(e, wp) < 0.5


def test_evaluate_refuses_unknown_parameters(tmp_path: Path) -> None:
    d = tmp_path / "set"
    d.mkdir()
    import cv2

    cv2.imwrite(str(d / "a.png"), (RGB * 255).astype(np.uint8))
    (d / "illuminants.csv").write_text("file,r,g,b\na.png,0.3,0.4,0.3\n")
    with pytest.raises(pf.ParameterError, match='unknown parameter "q"'):
        pf.evaluate(d, [("shades-of-grey", {"q": 3})])
    with pytest.raises(pf.ParameterError, match="methods"):
        pf.evaluate(d, 42)
    with pytest.raises(pf.ParameterError, match="methods"):
        pf.evaluate(d, [("shades-of-grey", 3)])
    with pytest.raises(FileNotFoundError):
        pf.evaluate(tmp_path / "nowhere")
    r = pf.evaluate(d, [("shades-of-grey", {"p": 4})])
    assert list(r) == ["shades-of-grey(p=4)"]
    assert r["shades-of-grey(p=4)"]["failures"] == []


def test_evaluate_lists_an_image_it_cannot_estimate_and_measures_the_rest(tmp_path: Path) -> None:
    d = tmp_path / "set"
    d.mkdir()
    import cv2

    cv2.imwrite(str(d / "a.png"), (RGB * 255).astype(np.uint8))
    cv2.imwrite(str(d / "dark.png"), np.zeros((8, 8, 3), np.uint8))
    (d / "illuminants.csv").write_text("file,r,g,b\na.png,0.3,0.4,0.3\ndark.png,1,1,1\n")
    r = pf.evaluate(d, ["grey-world"])["grey-world"]
    assert r["count"] == 1 and [i[0] for i in r["images"]] == ["a.png"]
    assert [f[0] for f in r["failures"]] == ["dark.png"] and "dark.png" in r["failures"][0][1]
    (d / "illuminants.csv").write_text("file,r,g,b\ndark.png,1,1,1\n")
    with pytest.raises(pf.DatasetError, match="no image could be estimated"):
        pf.evaluate(d, ["grey-world"])


# ---- colour, integration, intrinsic ------------------------------------------


def test_convert_names_the_argument() -> None:
    with pytest.raises(pf.ParameterError, match=r"^to: "):
        pf.convert(RGB, "cmyk")
    with pytest.raises(pf.ParameterError, match=r"^source: "):
        pf.convert(RGB, "rgb", source="cmyk")
    with pytest.raises(pf.DTypeError, match="out"):
        pf.convert(RGB, "hsv", out=np.zeros((6, 5, 3), np.float64))
    with pytest.raises(pf.ShapeError):
        pf.convert(RGB[..., :2], "hsv")


def test_integrate_refuses() -> None:
    with pytest.raises(pf.ShapeError):
        pf.integrate(NORMALS[..., :2])
    with pytest.raises(pf.PhotoformError, match="no valid pixel"):
        pf.integrate(np.full_like(NORMALS, np.nan))
    with pytest.raises(pf.ParameterError, match="pixel_pitch"):
        pf.integrate(NORMALS, pixel_pitch=0.0)
    with pytest.raises(pf.ParameterError, match="k"):
        pf.integrate(NORMALS, method="discontinuity", k=0.0)
    with pytest.raises(pf.ParameterError, match="method"):
        pf.integrate(NORMALS, method="spiral")


def test_compose_refuses_mismatched_shapes() -> None:
    with pytest.raises(pf.ShapeError, match="shading"):
        pf.compose(RGB, np.ones((6, 4), np.float32))


# ---- files --------------------------------------------------------------------


def test_load_dataset_bad_files(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        pf.load_dataset(tmp_path / "nowhere")
    (tmp_path / "file.txt").write_text("x")
    with pytest.raises(pf.DatasetError, match="not a folder"):
        pf.load_dataset(tmp_path / "file.txt")
    ok = pf.load_dataset(dataset(tmp_path / "ok"))
    assert ok.images.shape[0] == 3
    with pytest.raises(pf.DatasetError, match="0.png"):
        pf.load_dataset(dataset(tmp_path / "zero", b""))
    with pytest.raises(pf.DatasetError, match="0.png"):
        pf.load_dataset(dataset(tmp_path / "text", b"not a png at all"))
    with pytest.raises(pf.TooLargeError, match="0.png"):
        pf.load_dataset(dataset(tmp_path / "lying", lying_png(65535, 65535)))
    bad = dataset(tmp_path / "nan")
    (bad / "lights.txt").write_text("0.png 0 0 1\n1.png nan 0 1\n2.png 0 1 1\n")
    with pytest.raises(pf.DatasetError, match="line 2"):
        pf.load_dataset(bad)
    with pytest.raises(pf.ParameterError, match="light_z"):
        pf.load_dataset(tmp_path / "ok", light_z=-1.0)
    with pytest.raises(pf.ParameterError, match="layout"):
        pf.load_dataset(tmp_path / "ok", layout="polaroid")


BOMB_SCRIPT = textwrap.dedent(
    """
    import resource, sys
    import photoform as pf
    try:
        pf.load_dataset(sys.argv[1])
        print("LOADED")
    except pf.TooLargeError as e:
        print("REFUSED", e)
    print("MAXRSS_KB", resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
    """
)


def _rss_of_python(folder: Path, limit: str) -> tuple[str, int]:
    env = dict(os.environ, PHOTOFORM_MAX_MEMORY=limit)
    out = subprocess.run(
        [sys.executable, "-c", BOMB_SCRIPT, str(folder)],
        capture_output=True, text=True, env=env, timeout=120,
    )
    assert out.returncode == 0, out.stderr
    kb = int(out.stdout.split("MAXRSS_KB")[1])
    return out.stdout, kb


def test_decompression_bomb_is_refused_with_bounded_memory(tmp_path: Path) -> None:
    """A 20000 x 20000 PNG of zeros (2.6 MB on disk, 1.5 GiB as float)."""
    d = dataset(tmp_path / "bomb", zero_png(20_000, 20_000))
    assert (d / "0.png").stat().st_size < 5_000_000
    text, kb = _rss_of_python(d, "256M")
    assert "REFUSED" in text and "0.png" in text and "memory limit" in text, text
    # The refusal stays under the limit it was given (256 MiB), nowhere near
    # the bomb's 1.5 GiB. Python, numpy and the extension (with the CLI
    # linked in for photoform.ps_task) take 70-100 MB of it, 160 MB on a
    # loaded machine.
    assert kb < 256 * 1024, f"peak resident memory {kb} KB"
    print(f"bomb refused, peak RSS {kb / 1024:.1f} MiB")


def test_cli_bomb_peak_memory(tmp_path: Path, cli: Path) -> None:
    """The same bomb through the CLI, its peak memory read with getrusage."""
    d = dataset(tmp_path / "bomb", zero_png(20_000, 20_000))
    script = textwrap.dedent(
        f"""
        import resource, subprocess
        r = subprocess.run([{str(cli)!r}, "ps", {str(d)!r}, "-o", {str(tmp_path / 'out')!r}, "-q"],
                           capture_output=True, text=True)
        print(r.returncode, r.stderr.strip())
        print("MAXRSS_KB", resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)
        """
    )
    env = dict(os.environ, PHOTOFORM_MAX_MEMORY="256M")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=120)
    first, rss = out.stdout.split("MAXRSS_KB")
    assert first.startswith("1 photoform: error:") and "0.png" in first and "memory limit" in first, out.stdout
    kb = int(rss)
    assert kb < 60_000, f"peak resident memory of the CLI {kb} KB"
    assert not (tmp_path / "out").exists()
    print(f"CLI bomb refused, peak RSS {kb / 1024:.1f} MiB")
