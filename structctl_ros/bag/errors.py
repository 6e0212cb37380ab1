"""The error of the bag layer (part of the one hierarchy under
:class:`~structctl_ros.core.errors.StructCtlError`)."""
from __future__ import annotations

from structctl_ros.core.errors import StructCtlError

__all__ = ["BagError"]


class BagError(StructCtlError):
    """A bag could not be written, read or recovered."""
