"""Type stubs of the compiled photoform extension (hand-written, checked with mypy.stubtest)."""

from os import PathLike
from typing import Any, Dict, List, Optional, Sequence, Tuple, TypedDict, Union, final

import numpy as np
import numpy.typing as npt

__version__: str
__all__ = [
    "DTypeError",
    "Dataset",
    "DatasetError",
    "Integrability",
    "LightsError",
    "NormalMap",
    "ParameterError",
    "PhotoformError",
    "Scene",
    "ShapeError",
    "TooLargeError",
    "__version__",
    "angular_error",
    "auto_mask",
    "calibrate_lights",
    "compose",
    "convert",
    "correct",
    "decompose",
    "dominant_colour",
    "error_stats",
    "estimate_illuminant",
    "estimate_intensities",
    "evaluate",
    "ffcc_estimate",
    "get_num_threads",
    "integrability",
    "integrate",
    "lmse",
    "load_dataset",
    "matte_intensities",
    "photometric_stereo",
    "ps_task",
    "recolour",
    "recovery_error",
    "reject_images",
    "render",
    "render_mirror_sphere",
    "set_num_threads",
    "spread_lights",
]

_ArrayLike = npt.ArrayLike
_F32 = npt.NDArray[np.float32]

class PhotoformError(ValueError): ...
class ShapeError(PhotoformError): ...
class DTypeError(PhotoformError, TypeError): ...
class LightsError(PhotoformError): ...
class ParameterError(PhotoformError): ...
class DatasetError(PhotoformError): ...
class TooLargeError(PhotoformError, MemoryError): ...

class _ErrorStats(TypedDict):
    mean: float
    median: float
    p90: float
    max: float
    count: int

@final
class NormalMap:
    @property
    def albedo(self) -> _F32: ...
    @property
    def normals(self) -> _F32: ...
    @property
    def mask(self) -> npt.NDArray[np.bool_]: ...
    @property
    def lights_used(self) -> npt.NDArray[np.uint16]: ...
    @property
    def residual(self) -> _F32: ...
    @property
    def pixels_solved(self) -> int: ...
    @property
    def pixels_unsolved(self) -> int: ...
    @property
    def diffuse_profile(self) -> list[float] | None: ...

@final
class Integrability:
    @property
    def p(self) -> _F32: ...
    @property
    def q(self) -> _F32: ...
    @property
    def se(self) -> _F32: ...
    @property
    def outliers(self) -> int: ...
    @property
    def evaluated(self) -> int: ...
    @property
    def threshold(self) -> float: ...

@final
class Scene:
    @property
    def images(self) -> _F32: ...
    @property
    def normals(self) -> _F32: ...
    @property
    def depth(self) -> _F32: ...
    @property
    def mask(self) -> npt.NDArray[np.bool_]: ...
    @property
    def albedo(self) -> _F32: ...
    @property
    def lights(self) -> npt.NDArray[np.float64]: ...

@final
class Dataset:
    @property
    def name(self) -> str: ...
    @property
    def path(self) -> str: ...
    @property
    def layout(self) -> str: ...
    @property
    def images(self) -> _F32: ...
    @property
    def lights(self) -> npt.NDArray[np.float64]: ...
    @property
    def intensities(self) -> Optional[npt.NDArray[np.float64]]: ...
    @property
    def mask(self) -> Optional[npt.NDArray[np.bool_]]: ...
    @property
    def names(self) -> list[str]: ...
    @property
    def normals_gt(self) -> Optional[_F32]: ...
    @property
    def bits(self) -> int: ...

def _canonical_name(kind: str, name: str) -> str: ...
def photometric_stereo(
    images: _ArrayLike,
    lights: _ArrayLike,
    *,
    mask: Optional[_ArrayLike] = None,
    method: str = "least-squares",
    shadow_threshold: float = 0.0,
    saturation: Optional[float] = 1.0,
    intensities: Optional[_ArrayLike] = None,
    colour: str = "grey",
    clip: Optional[float] = None,
    trim_dark: float = 0.2,
    trim_bright: float = 0.2,
    max_iterations: int = 50,
    tolerance: float = 0.0001,
    cauchy_c: float = 2.385,
    huber_k: float = 1.345,
    tukey_c: float = 4.685,
    lobe_starts: int = 6,
    lobe_spread: float = 0.12,
    lobe_propagate: int = 0,
    lobe_profile: int = 1,
    lobe_bright: float = 0.1,
) -> NormalMap: ...
def reject_images(
    images: _ArrayLike,
    lights: _ArrayLike,
    *,
    mask: Optional[_ArrayLike] = None,
    min_light_z: float = 0.0,
    min_lit_fraction: float = 0.01,
) -> Tuple[List[int], List[Tuple[int, str]]]: ...
class _SphereCalibration(TypedDict):
    directions: npt.NDArray[np.float64]
    centre: Tuple[float, float]
    radius: float
    highlights: npt.NDArray[np.float64]

def calibrate_lights(images: _ArrayLike, mask: _ArrayLike) -> _SphereCalibration: ...
def matte_intensities(
    images: _ArrayLike, mask: _ArrayLike, directions: _ArrayLike, *, shape: str = "sphere"
) -> npt.NDArray[np.float64]: ...
def auto_mask(images: _ArrayLike) -> Tuple[npt.NDArray[np.bool_], float]: ...
def spread_lights(lights: _ArrayLike, n: int) -> List[int]: ...
def estimate_intensities(
    images: _ArrayLike, lights: _ArrayLike, *, mask: Optional[_ArrayLike] = None
) -> npt.NDArray[np.float64]: ...
def render_mirror_sphere(
    lights: _ArrayLike,
    *,
    size: Optional[Tuple[int, int]] = None,
    centre: Optional[Tuple[float, float]] = None,
    radius: float = 100.0,
    light_radius_deg: float = 1.0,
    brightness: float = 4.0,
    ambient: float = 0.05,
    supersample: int = 4,
) -> Tuple[_F32, npt.NDArray[np.bool_]]: ...
def integrability(
    normals: _ArrayLike, *, mask: Optional[_ArrayLike] = None, threshold: float = 0.005
) -> Integrability: ...
def integrate(
    data: Union[_ArrayLike, Tuple[_ArrayLike, _ArrayLike]],
    *,
    method: str = "average",
    mask: Optional[_ArrayLike] = None,
    pixel_pitch: float = 1.0,
    intrinsics: Optional[Tuple[float, float, float, float]] = None,
    k: float = 2.0,
) -> _F32: ...
def angular_error(
    normals: _ArrayLike, normals_gt: _ArrayLike, mask: Optional[_ArrayLike] = None
) -> _F32: ...
def error_stats(errors: _ArrayLike) -> _ErrorStats: ...
def render(
    shape: str = "sphere",
    *,
    lights: Optional[_ArrayLike] = None,
    n_lights: int = 12,
    elevation: float = 45.0,
    size: Union[int, Tuple[int, int], None] = None,
    albedo: Union[float, Tuple[float, float, float], str, None] = None,
    cast_shadows: bool = False,
    noise: float = 0.0,
    seed: int = 1,
    bits: Optional[int] = None,
    intensities: Optional[_ArrayLike] = None,
    specular: float = 0.0,
    shininess: float = 50.0,
) -> Scene: ...
def load_dataset(
    path: Union[str, PathLike[str]],
    layout: str = "auto",
    *,
    lights: Optional[Union[str, PathLike[str]]] = None,
    srgb: bool = False,
    light_z: float = 0.5,
    subtract_ambient: bool = True,
    directx: bool = False,
) -> Dataset: ...
def estimate_illuminant(
    image: _ArrayLike,
    method: str = "grey-world",
    *,
    p: Optional[float] = None,
    sigma: Optional[float] = None,
    percentile: Optional[float] = None,
    saturation: float = 0.95,
    black: float = 0.0,
    model: Union[str, PathLike[str], None] = None,
) -> npt.NDArray[np.float64]: ...
def ffcc_estimate(
    image: _ArrayLike,
    model: Union[str, PathLike[str], None] = None,
    *,
    saturation: float = 0.95,
    black: float = 0.0,
) -> Dict[str, Any]: ...
def correct(
    image: _ArrayLike,
    illuminant: Optional[Sequence[float]] = None,
    *,
    form: str = "neutral",
    clip: bool = False,
    dtype: Optional[str] = None,
) -> npt.NDArray[Any]: ...
def recovery_error(estimate: Sequence[float], truth: Sequence[float]) -> float: ...
def evaluate(
    path: Union[str, PathLike[str]],
    methods: Union[str, Sequence[Union[str, Tuple[str, Dict[str, float]]]], None] = None,
    *,
    saturation: float = 0.95,
    black: float = 0.0,
    srgb: bool = False,
    model: Union[str, PathLike[str], None] = None,
) -> Dict[str, Dict[str, Any]]: ...
def compose(albedo: _ArrayLike, shading: _ArrayLike, *, dtype: Optional[str] = None) -> npt.NDArray[Any]: ...
def dominant_colour(albedo: _ArrayLike, *, mask: Optional[_ArrayLike] = None) -> npt.NDArray[np.float64]: ...
def recolour(
    albedo: _ArrayLike,
    colour: Tuple[float, float, float],
    *,
    shading: Optional[_ArrayLike] = None,
    mask: Optional[_ArrayLike] = None,
) -> Tuple[Any, ...]: ...
def decompose(
    images: _ArrayLike,
    method: str = "retinex",
    *,
    mask: Optional[_ArrayLike] = None,
    grey_threshold: Optional[float] = None,
    chroma_threshold: Optional[float] = None,
    log_floor: float = 0.0001,
    lights: Optional[_ArrayLike] = None,
    intensities: Optional[_ArrayLike] = None,
) -> Tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]: ...
def lmse(
    correct: _ArrayLike,
    estimate: _ArrayLike,
    *,
    mask: Optional[_ArrayLike] = None,
    window: int = 20,
    step: int = 10,
) -> float: ...
def convert(
    image: _ArrayLike,
    to: str,
    source: str = "rgb",
    *,
    preset: str = "default",
    standard: Optional[str] = None,
    range: Optional[str] = None,
    encoding: Optional[str] = None,
    out: Optional[npt.NDArray[Any]] = None,
) -> npt.NDArray[Any]: ...
def set_num_threads(n: Optional[int]) -> None: ...
def get_num_threads() -> int: ...
def ps_task(argv: List[str]) -> str: ...
