"""Regularisation of cage fits: thin-plate-like smoothness of the refined surface and a pull to the start.

Both are sparse linear maps of the cage, built on the host with scipy and applied on device as
`StencilOperator`s:

- smoothness: the umbrella Laplacian of the level-`k` mesh applied to the level-`k` points,
  `L_k S_k P` (`(n_k, 3)`), whose squared norm is the discrete thin-plate (bending) energy of the refined
  surface; it also keeps the parameterisation even, so cage vertices cannot drift along the surface;
- pull: `P - P0`, a Tikhonov term toward the initial cage.

Weights are relative, so defaults work at any scale and sampling density: each term is scaled by
`n_points / n_rows`, so it counts as much as the data term per row at weight 1, and the smoothness residual
is multiplied by `4^(k - 2)` so that a weight means the same at every `levels` (`L_k S_k P` shrinks like the
squared edge length, a factor 4 per level).
"""

import dataclasses

import numpy as np
import scipy.sparse as sp

from .._errors import InputError
from .._inputs import check_number
from .._topology.mesh import Mesh

__all__ = ["Regularization", "resolve_regularization", "thin_plate_factors", "umbrella_laplacian"]


@dataclasses.dataclass(frozen=True)
class Regularization:
    """Weights of the regularisation terms of `fit_cage`.

    **Arguments:**

    - `smoothness`: final weight of the thin-plate-like energy of the level-`k` surface (relative, see the
      module docs). `0` disables it.
    - `pull`: weight of the pull toward the initial cage (relative: per vertex as much as a target point at 1).
    - `initial_smoothness`: smoothness weight of the first iteration; it decays geometrically by `decay` per
      iteration down to `smoothness` (a continuation that steadies fits from poor starts). `None` uses
      `smoothness` throughout.
    - `decay`: factor per iteration of that continuation, in `(0, 1]`.
    """

    smoothness: float = 1e-3
    pull: float = 0.0
    initial_smoothness: float | None = 1e-1
    decay: float = 0.5

    def __post_init__(self):
        for name in ("smoothness", "pull"):
            check_number(getattr(self, name), f"regularization {name}", minimum=0.0)
        if self.initial_smoothness is not None:
            check_number(self.initial_smoothness, "regularization initial_smoothness", minimum=0.0)
        check_number(self.decay, "regularization decay", minimum=0.0, strict_minimum=True, maximum=1.0)

    def smoothness_at(self, iteration: int) -> float:
        """The smoothness weight used in outer iteration `iteration` (0-based)."""
        if self.initial_smoothness is None or self.initial_smoothness <= self.smoothness:
            return float(self.smoothness)
        return float(max(self.smoothness, self.initial_smoothness * self.decay**iteration))


def resolve_regularization(value: "Regularization | float | dict | None") -> Regularization:
    """`Regularization` from `None`/`0` (none), a float (the smoothness weight, no continuation), a dict of
    `Regularization` fields, or a `Regularization`. Raises `TypeError` for anything else."""
    if value is None or (isinstance(value, (int, float)) and not isinstance(value, bool) and value == 0):
        return Regularization(0.0, 0.0, None)
    if isinstance(value, Regularization):
        return value
    if isinstance(value, dict):
        unknown = set(value) - {f.name for f in dataclasses.fields(Regularization)}
        if unknown:
            raise InputError(f"regularization has no fields {sorted(unknown)}; it has smoothness, pull, "
                             "initial_smoothness and decay")
        return Regularization(**value)
    if isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool):
        return Regularization(float(value), 0.0, None)
    raise TypeError(
        f"regularization must be None, a float (smoothness weight), a dict or ccjax.Regularization, got {value!r}"
    )


def umbrella_laplacian(mesh: Mesh) -> sp.csr_array:
    """The umbrella Laplacian of `mesh` as a `(V, V)` scipy CSR array.

    `(L x)_i = x_i - mean of x over i's edge neighbours` (0 rows for isolated vertices).
    """
    n = mesh.n_vertices
    a, b = mesh.edges[:, 0], mesh.edges[:, 1]
    adjacency = sp.csr_array(
        (np.ones(2 * len(a)), (np.concatenate([a, b]), np.concatenate([b, a]))), shape=(n, n)
    )
    degree = np.asarray(adjacency.sum(axis=1)).ravel()
    used = degree > 0
    inverse = np.where(used, 1.0 / np.maximum(degree, 1.0), 0.0)
    return sp.csr_array(sp.diags_array(used.astype(np.float64)) - sp.diags_array(inverse) @ adjacency)


def thin_plate_factors(refined_mesh: Mesh, level_matrices: list[sp.csr_array]) -> list[sp.csr_array]:
    """The factors `[S_1, ..., S_k, 4^(k - 2) L_k]` of the smoothness residual map of the cage (module docs).

    **Arguments:** `refined_mesh` (the level-`k` mesh), `level_matrices` (the `k` per-level refinement
    matrices, `S_l` of shape `(n_l, n_{l-1})`).

    **Returns:** the `k + 1` factors; their product is `(n_k, V)`. Kept as a chain (not multiplied out) so that
    `StencilOperator.from_factors` applies narrow per-level stencils; the composite's transpose would be
    hundreds of entries wide.
    """
    levels = len(level_matrices)
    laplacian = sp.csr_array((4.0 ** (levels - 2)) * umbrella_laplacian(refined_mesh))
    return [sp.csr_array(m) for m in level_matrices] + [laplacian]
