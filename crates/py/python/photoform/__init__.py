"""photoform: image formation from Python.

Photometric stereo (albedo and normals from images under known lights),
integrability, integration into depth, a Lambertian renderer, dataset
readers, colour spaces, intrinsic images (compose, recolour, Retinex / Weiss /
photometric-stereo decompositions, the MIT LMSE) and colour constancy (the
Grey-World family), backed by a Rust core
that runs with the GIL released.

Conventions
-----------
* Arrays are ``[row, column, channel]``, row 0 at the image top; stacks are
  ``(n, h, w)`` or ``(n, h, w, 3)``.
* Frame: x to the image right, y to the image top, z towards the camera;
  light vectors point from the surface towards the light.
* Intensities are linear. ``uint8`` and ``uint16`` images are divided by
  255 and 65535, ``float64`` is cast to ``float32``. C-ordered ``float32``,
  ``uint8``, ``uint16`` and ``bool`` arrays are read in place; ``float64``
  and other memory orders (a transposed or strided view) may be copied to
  ``float32`` first, and a copy over the memory limit is refused before it
  is made.
"""

# The exported names are the extension's own list (every class, function
# and exception it registers); the stubs in _photoform.pyi spell them out.
from ._photoform import *  # noqa: F401,F403
from ._photoform import __all__, __version__  # noqa: F401
