"""`ChartProbes`: the surface's Jacobian in the cage as explicit sparse rows, read off with a few probes.

The limit surface over a cage face depends only on the vertices of the faces that share a vertex with it
(its *support*: 16 vertices for a regular quad, `2n + 8` next to a valence-`n` vertex). Colour the cage
vertices so that no support holds two vertices of one colour (`K` colours, about 16-30); then evaluating
the surface of the `K` indicator vectors of the colours (one evaluation of `(V, K)` control points) gives,
for every point, the weight of the one vertex of each colour in its support: the point's row of the
Jacobian, `K` weights at the indices `supports[:, chart]`.

Those rows replace the evaluator's own forward and transposed linearisation inside the compiled solves: the
solve then holds one copy of the evaluator instead of three, which is most of its compile time. They are applied
colour by colour (`sparse_rows_apply`): the vertex of colour `k` of every chart (`(n_charts, d)`, a small gather),
then per point the row of its chart, scaled by its weight. On Nefertiti's cage (35,002 points, 832 vertices, 32
colours) that takes 1.5 ms forward and 2.5 ms transposed, against 6.5 and 5.0 ms for one `(n, K, d)` gather
contracted with an `einsum` (a batch of `n` tiny dots, slow on XLA:CPU) and its scatter-add of `n K` rows; a
fit's round took 1.06-1.20 s instead of 1.46-1.67 s (the same process, colours in a `scan`).
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp
from jaxtyping import Array, Float, Int

from .._topology.mesh import Mesh
from .residuals import inset_anchor

__all__ = ["ChartProbes", "face_supports", "probed_surface_points", "sparse_rows_apply", "vertex_colours"]


def face_supports(mesh: Mesh) -> sp.csr_array:
    """`(n_faces, V)` boolean incidence of every face's support (module docs)."""
    face = np.repeat(np.arange(mesh.n_faces), mesh.face_sizes)
    incidence = sp.csr_array((np.ones(len(face)), (face, mesh.face_verts)), shape=(mesh.n_faces, mesh.n_vertices))
    support = (incidence @ incidence.T) @ incidence
    support.data[:] = 1.0
    return sp.csr_array(support)


def vertex_colours(support: sp.csr_array, seed: int = 0) -> Int[np.ndarray, " V"]:
    """`(V,)` colours such that no row of `support` (`(n_sets, V)`) holds two vertices of one colour.

    Jones-Plassmann rounds (vectorised): every uncoloured vertex whose random priority beats all its uncoloured
    neighbours takes the smallest colour none of its neighbours has.
    """
    n = support.shape[1]
    conflict = sp.csr_array(support.T @ support)
    conflict.setdiag(0)
    conflict.eliminate_zeros()
    rows = np.repeat(np.arange(n), np.diff(conflict.indptr))
    cols = conflict.indices
    priority = np.random.default_rng(seed).permutation(n)
    colour = np.full(n, -1)
    while (colour < 0).any():
        open_ = colour < 0
        rival = np.zeros(n, np.int64) - 1
        live = open_[cols]
        np.maximum.at(rival, rows[live], priority[cols[live]])
        chosen = open_ & (priority > rival)
        n_colours = int(colour.max()) + 2
        used = np.zeros((n, n_colours), bool)
        taken = colour[cols] >= 0
        used[rows[taken], colour[cols[taken]]] = True
        free = np.argmin(used, axis=1)
        colour[chosen] = free[chosen]
    return colour


class ChartProbes(eqx.Module):
    """The probes of the cage's colours and, per chart, the vertex of each colour in its support (module docs).

    **Arguments:** `mesh` (the cage), `dtype`.

    **Attributes:** `probes (V, K)` (the indicator vectors of the colours), `supports (K, n_charts)` int32
    (the vertex of each colour in the support of the chart's face, 0 where none: its weight is 0).
    """

    probes: Float[Array, "V K"]
    supports: Int[Array, "K n_charts"]

    def __init__(self, mesh: Mesh, dtype):
        support = face_supports(mesh)
        colour = vertex_colours(support)
        k = int(colour.max()) + 1
        by_face = np.zeros((mesh.n_faces, k), np.int32)
        face = np.repeat(np.arange(mesh.n_faces), np.diff(support.indptr))
        by_face[face, colour[support.indices]] = support.indices
        chart_face, _ = mesh.ptex_faces()
        self.probes = jax.device_put(np.eye(k, dtype=dtype)[colour])
        self.supports = jax.device_put(np.ascontiguousarray(by_face[chart_face].T))

    @property
    def n_colours(self) -> int:
        return self.probes.shape[1]


def sparse_rows_apply(
    weights: Float[Array, "n K"], chart: Int[Array, " n"], supports: Int[Array, "K n_charts"], x: Float[Array, "V d"]
) -> Float[Array, "n d"]:
    """`out[i] = sum_k weights[i, k] x[supports[k, chart[i]]]`, colour by colour in a `scan` (module docs: as
    fast as the colours unrolled, and it compiles 2-3 s faster); its transpose, derived by JAX, scatter-adds
    into `(n_charts, d)` per colour, then into `x`'s rows."""

    def colour(out, weight_and_vertex):
        weight, vertex = weight_and_vertex  # (n,), (n_charts,)
        rows = x.at[vertex].get(mode="promise_in_bounds").at[chart].get(mode="promise_in_bounds")
        return out + weight[:, None] * rows, None

    out, _ = jax.lax.scan(colour, jnp.zeros((chart.shape[0], x.shape[1]), x.dtype), (weights.T, supports))
    return out


def probed_surface_points(
    evaluator,
    probes: Float[Array, "V K"],
    supports: Int[Array, "K n_charts"],
    points: Float[Array, "V 3"],
    chart: Int[Array, " n"],
    uv: Float[Array, "n 2"],
) -> tuple[Float[Array, "n 3"], Float[Array, "n 3"], Float[Array, "n 3"]]:
    """`residuals.surface_points(..., tangents=True)` with its derivative in `points` as explicit sparse rows.

    The values are the evaluator's (positions and tangents at `residuals.inset_anchor(uv)` (`TANGENT_INSET`
    inside the chart), extended to first order from there, as `residuals.surface_points`); the derivative in
    `points` is `sum_k W[i, k] dP[supports[k, chart[i]]]`, `W` the surface of the `probes` (module docs) evaluated
    in the same call, so that forward mode and its transpose never trace the evaluator.

    **Returns:** `(position, du, dv)`, `(n, 3)` each; `du`, `dv` carry no gradient.
    """
    anchor = inset_anchor(uv)
    fixed = jax.lax.stop_gradient(points)
    position, du, dv = evaluator.evaluate(fixed, chart, anchor[:, 0], anchor[:, 1], derivatives=1)
    weights = evaluator(probes.astype(fixed.dtype), chart, anchor[:, 0], anchor[:, 1])
    offset = uv - anchor
    position = position + sparse_rows_apply(weights, chart, supports, points - fixed)
    return position + du * offset[:, :1] + dv * offset[:, 1:], du, dv
