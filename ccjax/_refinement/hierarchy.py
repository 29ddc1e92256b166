"""Several levels of refinement on the host: the meshes of every level, the per-level stencil matrices and
their product, and refining positions with numpy/scipy alone (no JAX)."""

import functools

import numpy as np
import scipy.sparse as sp
from jaxtyping import Float

from .._errors import InputError
from .._inputs import check_positions
from .._topology.mesh import Mesh
from .._topology.validate import MAX_INDEX
from .refine import child_mesh, stencils

__all__ = ["Hierarchy", "check_levels", "compose", "hierarchy", "subdivide"]


class Hierarchy:
    """`levels` refinements of a mesh (host only). Unpacks as `(meshes, matrices)`.

    **Attributes:** `meshes`, the `levels + 1` meshes of levels `0..levels`; `matrices`, the `levels` per-level
    stencil matrices (scipy CSR, `matrices[l]` maps level-`l` points to level `l + 1`), assembled on first use
    (many uses need only the meshes, and `subdivision_operator` builds its device tables from the meshes).
    """

    def __init__(self, meshes: tuple[Mesh, ...], matrices: tuple[sp.csr_array, ...] | None = None):
        self.meshes = tuple(meshes)
        if matrices is not None:
            self.__dict__["matrices"] = tuple(matrices)

    @functools.cached_property
    def matrices(self) -> tuple[sp.csr_array, ...]:
        return tuple(stencils(mesh) for mesh in self.meshes[:-1])

    def __iter__(self):
        return iter((self.meshes, self.matrices))

    def __len__(self) -> int:
        return 2

    def __getitem__(self, index):
        return (self.meshes, self.matrices)[index]

    def __repr__(self) -> str:
        return f"Hierarchy(levels={self.levels}, mesh={self.mesh!r})"

    @property
    def levels(self) -> int:
        return len(self.meshes) - 1

    @property
    def mesh(self) -> Mesh:
        """The finest (level-`levels`) mesh."""
        return self.meshes[-1]

    def composite(self, level: int | None = None) -> sp.csr_array:
        """`(n_vertices at level, n_vertices at 0)`: the product of the matrices up to `level` (default all)."""
        level = self.levels if level is None else level
        return compose(self.matrices[:level], self.meshes[0].n_vertices)


def hierarchy(mesh: Mesh, levels: int) -> Hierarchy:
    """Refines `mesh` `levels` times on the host: the meshes of every level (the per-level matrices follow on
    first use of `Hierarchy.matrices`)."""
    levels = check_levels(mesh, levels)
    meshes = [mesh]
    for _ in range(int(levels)):
        meshes.append(child_mesh(meshes[-1]))
    return Hierarchy(tuple(meshes))


def check_levels(mesh: Mesh, levels) -> int:
    """`levels` as an int, or an `InputError` unless it is an integer `>= 0` whose level-`levels` mesh fits int32
    tables (every level multiplies the corners by 4)."""
    if not isinstance(mesh, Mesh):
        raise InputError(f"expected a ccjax.Mesh, got {type(mesh).__name__}")
    if isinstance(levels, (bool, np.bool_)) or not isinstance(levels, (int, np.integer)) or levels < 0:
        raise InputError(f"levels must be a non-negative integer, got {levels!r}")
    corners = mesh.n_corners * 4 ** int(levels)
    if corners > MAX_INDEX:
        raise InputError(
            f"levels={int(levels)} is too deep for this mesh: its level-{int(levels)} mesh would have {corners:.3g} "
            f"face corners, beyond the {MAX_INDEX} that ccjax's int32 tables index"
        )
    return int(levels)


def compose(matrices, n_in: int) -> sp.csr_array:
    """The product `matrices[-1] @ ... @ matrices[0]` (the `(n_in, n_in)` identity for an empty list)."""
    composite = sp.identity(n_in, format="csr")
    for matrix in matrices:
        composite = matrix @ composite
    return sp.csr_array(composite)


def subdivide(mesh: Mesh, positions, levels: int) -> tuple[Mesh, Float[np.ndarray, "n_fine d"]]:
    """Refines `levels` times on the host (numpy/scipy).

    **Arguments:** the cage `mesh`, its `positions (n_vertices, d)`, the number of `levels >= 0`.

    **Returns:** `(fine_mesh, fine_positions (fine_mesh.n_vertices, d))` as float64.
    """
    check_levels(mesh, levels)
    points = check_positions(mesh, positions)
    meshes, matrices = hierarchy(mesh, levels)
    for matrix in matrices:
        points = matrix @ points
    return meshes[-1], points
