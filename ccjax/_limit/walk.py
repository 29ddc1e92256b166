"""Walking chart points across chart seams on the device (`ChartWalk`), the JAX twin of `PtexCharts.walk`.

A point `(chart, u, v)` whose `(u, v)` leaves `[0, 1]^2` crosses the side it left by into the neighbouring
level-1 quad, at the same depth and the mirrored position along the shared side, until it lies inside a quad
(`_ptex.walk_hop`, the arithmetic shared with the host walk); at a side that may not be crossed (a boundary,
the side of a hole, and optionally an infinitely sharp crease) it is clamped. The map is continuous across
every shared side, so a point on a seam keeps its surface position.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .._operators.vectors import to_device
from .._ptex import WalkTables, rotate, walk_hop

__all__ = ["ChartWalk"]

# Chart directions -u, +u, -v, +v and the local side a direction leaves by: side 0 is t < 0, 1 is s > 1,
# 2 is t > 1, 3 is s < 0.
_DIRECTIONS = jnp.array([[-1, 0], [1, 0], [0, -1], [0, 1]])


class ChartWalk(eqx.Module):
    """Level-1 quads of a cage as device arrays (see `_ptex.WalkTables`), and walks across them.

    `creased` (static): whether some side is an infinitely sharp crease."""

    chart: Int[Array, " n"]
    origin: Float[Array, "n 2"]
    rot: Int[Array, " n"]
    depth: Int[Array, " n"]
    twin: Int[Array, " c"]
    crease: Bool[Array, " c"]
    cells: Int[Array, " n_charts"]
    first: Int[Array, " n_charts"]
    table: Int[Array, " n"]
    creased: bool = eqx.field(static=True)

    def __init__(self, tables: WalkTables, dtype):
        self.chart = to_device(tables.chart, np.int32)
        self.origin = to_device(tables.origin, dtype)
        self.rot = to_device(tables.rot, np.int32)
        self.depth = to_device(tables.depth, np.int32)
        self.twin = to_device(tables.twin, np.int32)
        self.crease = to_device(tables.crease)
        self.cells = to_device(tables.cells, np.int32)
        self.first = to_device(tables.first, np.int32)
        self.table = to_device(tables.table, np.int32)
        self.creased = bool(tables.crease.any())

    def _twin(self, cross_creases):
        if cross_creases is True:
            return self.twin
        return jnp.where(self.crease & ~jnp.asarray(cross_creases), -1, self.twin)

    def locate(self, chart: Int[Array, " n"], uv: Float[Array, "n 2"]) -> tuple[Int[Array, " n"], Float[Array, "n 2"]]:
        """The level-1 quad holding each chart point (`uv` clamped) and the point in its local coordinates."""
        cells = self.cells[chart]
        ij = jnp.clip(jnp.floor(jnp.clip(uv, 0.0, 1.0) * cells[:, None]).astype(jnp.int32), 0, cells[:, None] - 1)
        quad = self.table[self.first[chart] + ij[:, 0] * cells + ij[:, 1]]
        scale = jnp.ldexp(jnp.ones_like(uv[:, 0]), self.depth[quad])
        return quad, scale[:, None] * rotate(jnp, uv - self.origin[quad], -self.rot[quad])

    def to_chart(self, quad: Int[Array, " n"], st: Float[Array, "n 2"]) -> tuple[Int[Array, " n"], Float[Array, "n 2"]]:
        """Chart points of local coordinates `st` in level-1 quads `quad`."""
        h = jnp.ldexp(jnp.ones_like(st[:, 0]), -self.depth[quad])
        uv = self.origin[quad] + h[:, None] * rotate(jnp, st, self.rot[quad])
        return self.chart[quad], jnp.clip(uv, 0.0, 1.0)

    def walk(
        self, chart: Int[Array, " n"], uv: Float[Array, "n 2"], *, hops: int = 4, cross_creases: bool = True
    ) -> tuple[Int[Array, " n"], Float[Array, "n 2"]]:
        """Moves chart points with `uv` outside `[0, 1]^2` into the chart they walk into (clamped where blocked).

        **Arguments:** `chart (n,)`, `uv (n, 2)`; `hops`, the most level-1 quads crossed (static);
        `cross_creases`, whether infinitely sharp creases may be crossed (a bool, possibly traced).

        **Returns:** `(chart, uv)`, every `uv` in `[0, 1]^2`; points inside their chart are unchanged.
        """
        outside = ~jnp.all((uv >= 0.0) & (uv <= 1.0), axis=1)
        quad, st = self.locate(chart, uv)
        # Local coordinates of the unclamped point (locate clamps to find the quad).
        scale = jnp.ldexp(jnp.ones_like(uv[:, 0]), self.depth[quad])
        st = scale[:, None] * rotate(jnp, uv - self.origin[quad], -self.rot[quad])
        twin = self._twin(cross_creases)
        # A loop, not unrolled: one hop compiled once (the hops are cheap; their compile is not).
        quad, st = jax.lax.fori_loop(0, hops, lambda _, state: walk_hop(jnp, twin, *state)[:2], (quad, st))
        new_chart, new_uv = self.to_chart(quad, jnp.clip(st, 0.0, 1.0))
        return jnp.where(outside, new_chart, chart), jnp.where(outside[:, None], new_uv, uv)

    def blocked(self, chart: Int[Array, " n"], uv: Float[Array, "n 2"], *, cross_creases: bool) -> Bool[Array, "n 4"]:
        """`(n, 4)`: whether each point lies on a side of its chart that may not be crossed, facing `-u`, `+u`,
        `-v`, `+v` (a boundary, a hole, or a crease when `cross_creases` is false)."""
        quad, st = self.locate(chart, uv)
        twin = self._twin(cross_creases)
        local = rotate(jnp, _DIRECTIONS[None].astype(uv.dtype), -self.rot[quad][:, None])  # (n, 4, 2)
        side = jnp.where(local[..., 1] < 0, 0, jnp.where(local[..., 0] > 0, 1, jnp.where(local[..., 1] > 0, 2, 3)))
        s, t = st[:, 0:1], st[:, 1:2]
        on_side = jnp.where(side == 0, t <= 0.0, jnp.where(side == 1, s >= 1.0, jnp.where(side == 2, t >= 1.0, s <= 0.0)))
        return on_side & (twin[4 * quad[:, None] + side] < 0)
