from ._photoform import *
from ._photoform import __all__ as __all__
from ._photoform import __version__ as __version__
