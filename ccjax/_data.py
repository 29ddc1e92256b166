"""Data shipped inside the package (public domain only)."""

import importlib.resources
import os

__all__ = ["bundled_cage", "bundled_path", "cage_path", "CAGES"]

CAGES = {"spot": "spot_control_mesh.obj"}


def bundled_path(name: str) -> str:
    """Filesystem path of a bundled file in `ccjax/data/`."""
    path = importlib.resources.files("ccjax") / "data" / name
    if not path.is_file():
        raise FileNotFoundError(f"no bundled file {name!r} in ccjax/data")
    return os.fspath(path)


def bundled_cage(name: str = "spot"):
    """`(mesh, positions)` of a bundled control cage: `"spot"` (Keenan Crane's Spot, public domain)."""
    from ._obj import load_obj

    return load_obj(cage_path(name))


def cage_path(name: str) -> str:
    """Filesystem path of a bundled cage's OBJ file."""
    if name not in CAGES:
        raise ValueError(f"unknown bundled cage {name!r}; available: {sorted(CAGES)}")
    return bundled_path(CAGES[name])
