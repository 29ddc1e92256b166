"""Data shipped inside the package (public domain only): control cages and scans, by name."""

import importlib.resources
import os

import numpy as np
from jaxtyping import Float

from .._errors import InputError
from .._topology.mesh import Mesh
from ._obj import load_obj

__all__ = ["BUNDLED_CAGES", "bundled_cage", "bundled_path", "cage_path"]

_CAGE_FILES = {"spot": "spot_control_mesh.obj"}
BUNDLED_CAGES = tuple(sorted(_CAGE_FILES))
"""Names accepted by `bundled_cage` (and by the CLI in place of an OBJ file)."""


def bundled_path(name: str) -> str:
    """Filesystem path of a bundled file in `ccjax/data/`."""
    path = importlib.resources.files("ccjax") / "data" / name
    if not path.is_file():
        raise FileNotFoundError(f"no bundled file {name!r} in ccjax/data")
    return os.fspath(path)


def bundled_cage(name: str = "spot", boundary: str | None = None) -> tuple[Mesh, Float[np.ndarray, "n_vertices 3"]]:
    """`(mesh, positions (n_vertices, 3))` of a bundled control cage: `"spot"` (Keenan Crane's Spot, public
    domain). `boundary` overrides the file's boundary rule, as in `load_obj`."""
    return load_obj(cage_path(name), boundary=boundary)


def cage_path(name: str) -> str:
    """Filesystem path of a bundled cage's OBJ file."""
    if name not in _CAGE_FILES:
        raise InputError(f"unknown bundled cage {name!r}; available: {list(BUNDLED_CAGES)}")
    return bundled_path(_CAGE_FILES[name])
