"""Material laws of the cell continuum, registered in cellmig.registries.MATERIALS."""
from . import neohookean  # noqa: F401
from .base import MaterialLaw, MaterialResponse  # noqa: F401
