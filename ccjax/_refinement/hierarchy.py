"""Several levels of refinement on the host: the meshes of every level, per-level stencil matrices, their
product, and refining positions with numpy/scipy alone (no JAX)."""

import numpy as np
import scipy.sparse as sp

from .._inputs import check_positions
from .._topology.mesh import Mesh
from .refine import refine

__all__ = ["compose", "refinement_matrices", "subdivide"]


def refinement_matrices(mesh: Mesh, levels: int) -> tuple[list[Mesh], list[sp.csr_array]]:
    """The meshes of levels `0..levels` and the per-level scipy stencil matrices (host only)."""
    if int(levels) != levels or levels < 0:
        raise ValueError(f"levels must be a non-negative integer, got {levels!r}")
    meshes, matrices = [mesh], []
    for _ in range(int(levels)):
        child, matrix = refine(meshes[-1])
        meshes.append(child)
        matrices.append(matrix)
    return meshes, matrices


def compose(matrices: list[sp.csr_array], n_in: int) -> sp.csr_array:
    """The product `matrices[-1] @ ... @ matrices[0]` (identity for an empty list)."""
    composite = sp.identity(n_in, format="csr")
    for matrix in matrices:
        composite = matrix @ composite
    return sp.csr_array(composite)


def subdivide(mesh: Mesh, positions, levels: int = 1) -> tuple[Mesh, np.ndarray]:
    """Refines `levels` times on the host (numpy/scipy): returns the level-`k` mesh and its points."""
    points = check_positions(mesh, positions)
    meshes, matrices = refinement_matrices(mesh, levels)
    for matrix in matrices:
        points = matrix @ points
    return meshes[-1], points
