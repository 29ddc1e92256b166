"""Refinement differentiable in the crease sharpness: OpenSubdiv's semi-sharp rules with traced `s`.

For a fixed topology the stencils of one level of Catmull-Clark refinement have a fixed index pattern: a
face point reads its face's vertices; an edge point its two ends and the two face points beside it; a
vertex point itself, its edge neighbours and the face points around it. The smooth rule reads all of these
and every crease, corner and dart rule reads a subset, so only the weights depend on the sharpness. They
are functions of `s` that are piecewise linear at each level (`_refinement/refine.py`'s `_Creases`, and
`_refinement/rules.py`):

- edge points blend the midpoint with the smooth rule by `b = s` while a half of the edge decays to zero
  in the child (`b = 1` otherwise);
- vertex points follow the vertex's rule from its sharpness and its number of sharp edges, and blend the
  parent rule with the child rule by the transition weight (the mean of the sharpnesses that decay to zero,
  clamped to 1) when the rule changes;
- children get `s - 1` (0 below 1), or Chaikin's `3/4 s + 1/4 mean(others) - 1`; `s >= 10` is infinite.

`SharpnessLevel` holds one level's index pattern (built on the host once, vectorised numpy) and computes
the weights with `jnp` from traced sharpness, then applies them with gathers; `SharpnessRefinement` chains
the levels, decaying `s` from level to level. The values equal `ccjax.refine` with the same tags (boundary
edges infinitely sharp, `"edge_and_corner"` corners sharpened). The derivative with respect to `s` exists
everywhere but at the integers (where a level's weights change slope) and at `s = 0`, where a rule changes:
there the derivative is the one of the positive side for edge points (`b = s`), and OpenSubdiv's rules
themselves jump when the number of sharp edges at a vertex changes (a dart becomes a crease).
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .._refinement.refine import SMOOTH_TRIANGLE_FACE_WEIGHT
from .._refinement.rules import INFINITE_SHARPNESS, Rule, incidences
from .._topology.mesh import Mesh

__all__ = ["SharpnessLevel", "SharpnessRefinement", "decay"]

_SMOOTH, _DART, _CREASE, _CORNER = int(Rule.SMOOTH), int(Rule.DART), int(Rule.CREASE), int(Rule.CORNER)


def decay(s: Array) -> Array:
    """Uniform sharpness decay: `s - 1`, 0 for `s <= 1`, infinite (`>= 10`) stays 10."""
    return jnp.where(s >= INFINITE_SHARPNESS, INFINITE_SHARPNESS, jnp.where(s > 1.0, s - 1.0, 0.0))


def _rule(sharp: Array, sharp_edges: Array) -> Array:
    """`Rule` values (int32) from whether a vertex is sharp and its number of sharp incident edges."""
    by_count = jnp.asarray([_SMOOTH, _DART, _CREASE, _CORNER], dtype=jnp.int32)[jnp.minimum(sharp_edges, 3)]
    return jnp.where(sharp, _CORNER, by_count)


def _clamp1(x: Array) -> Array:
    """`min(x, 1)` with derivative 1 below 1 (`jnp.minimum` halves it at the tie)."""
    return jnp.where(x > 1.0, 1.0, x)


def _padded_groups(group: np.ndarray, values: np.ndarray, n_groups: int) -> tuple[np.ndarray, np.ndarray]:
    """`(table (n_groups, width), counts (n_groups,))`: `values` grouped by `group`, padded with 0."""
    counts = np.bincount(group, minlength=n_groups)
    order = np.argsort(group, kind="stable")
    start = np.zeros(n_groups + 1, dtype=np.int64)
    np.cumsum(counts, out=start[1:])
    rank = np.arange(len(group)) - start[group[order]]
    table = np.zeros((n_groups, max(int(counts.max(initial=0)), 1)), dtype=np.int32)
    table[group[order], rank] = values[order]
    return table, counts


class SharpnessLevel(eqx.Module):
    """One level of refinement as a fixed index pattern whose weights are computed from the sharpness.

    Build it with `SharpnessLevel.build(mesh, child)` (host); call `level(x, edge_sharpness,
    vertex_sharpness)` with the level's points `x (V, d)`, the user sharpness of its edges `(E,)` (in
    `mesh.edges` order) and vertices `(V,)`: it returns the child points `(V + F + E, d)` in `refine`'s order
    and the child's edge `(E_child,)` and vertex `(V + F + E,)` sharpness.

    **Attributes:** index tables (int32) and constant masks: `face_verts (F, S)` / `face_weights (F, S)`
    (`1 / size`, 0 in padding), `edge_verts (E, 2)`, `edge_faces (E, 2)`, `interior (E,)` (two faces),
    `smooth_end`/`smooth_face (E,)` (the smooth edge rule, the triangle option included), `vertex_edges (V, K)`
    and `vertex_ends (V, K)` (incident edges and which end the vertex is), `vertex_faces (V, Kf)`,
    `valence`/`n_faces (V,)`, `sharpened (V,)` (`"edge_and_corner"` corners), `child_edge_source
    (E_child,)` (which half of which edge each child edge is: `2 e + j`, or `2 E` for edges inside faces);
    `chaikin` (static bool).
    """

    face_verts: Int[Array, "F S"]
    face_weights: Float[Array, "F S"]
    edge_verts: Int[Array, "E 2"]
    edge_faces: Int[Array, "E 2"]
    interior: Bool[Array, " E"]
    smooth_end: Float[Array, " E"]
    smooth_face: Float[Array, " E"]
    vertex_edges: Int[Array, "V K"]
    vertex_ends: Int[Array, "V K"]
    vertex_faces: Int[Array, "V Kf"]
    valence: Int[Array, " V"]
    n_faces: Int[Array, " V"]
    sharpened: Bool[Array, " V"]
    child_edge_source: Int[Array, " E_child"]
    chaikin: bool = eqx.field(static=True)

    @classmethod
    def build(cls, mesh: Mesh, child: Mesh) -> "SharpnessLevel":
        """The index pattern of refining `mesh` into `child` (its refinement, from `ccjax.refine` or
        `ccjax.hierarchy`), host numpy, vectorised. Tags of the meshes are ignored (only the options count)."""
        n_v, n_f, n_e = mesh.n_vertices, mesh.n_faces, mesh.n_edges
        face_verts, sizes = _padded_groups(mesh.corner_face, mesh.face_verts, n_f)
        width = face_verts.shape[1]
        face_weights = np.where(np.arange(width)[None, :] < sizes[:, None], 1.0 / sizes[:, None], 0.0)

        edge_faces, _ = _padded_groups(mesh.corner_edge, mesh.corner_face, n_e)
        edge_faces = np.concatenate([edge_faces, np.zeros((n_e, 2 - edge_faces.shape[1]), np.int32)], axis=1)
        edge_faces[:, 1] = np.where(mesh.edge_n_faces == 2, edge_faces[:, 1], edge_faces[:, 0])
        smooth_end, smooth_face = _smooth_edge_weights(mesh)

        vertex, _, edge = incidences(mesh.edges)
        vertex_inc, valence = _padded_groups(vertex, np.arange(2 * n_e), n_v)
        vertex_faces, n_faces = _padded_groups(mesh.face_verts, mesh.corner_face, n_v)
        sharpened = np.zeros(n_v, dtype=bool)
        if mesh.boundary == "edge_and_corner":
            sharpened = (mesh.vertex_n_faces == 1) & (mesh.vertex_valence == 2)

        halves = np.stack([mesh.edges.reshape(-1), np.repeat(n_v + n_f + np.arange(n_e), 2)], axis=1)
        child_ids = child.edge_index(halves)
        if (child_ids < 0).any() or child.n_vertices != n_v + n_f + n_e:
            raise ValueError("SharpnessLevel.build: `child` is not the refinement of `mesh`")
        source = np.full(child.n_edges, 2 * n_e, dtype=np.int32)
        source[child_ids] = np.arange(2 * n_e)
        as_int = lambda a: jnp.asarray(a, dtype=jnp.int32)  # noqa: E731
        return cls(
            as_int(face_verts),
            jnp.asarray(face_weights),
            as_int(mesh.edges),
            as_int(edge_faces),
            jnp.asarray(mesh.edge_n_faces == 2),
            jnp.asarray(smooth_end),
            jnp.asarray(smooth_face),
            as_int(edge[vertex_inc]),
            as_int(vertex_inc % 2),
            as_int(vertex_faces),
            as_int(valence),
            as_int(n_faces),
            jnp.asarray(sharpened),
            as_int(source),
            mesh.crease_method == "chaikin",
        )

    @property
    def n_vertices(self) -> int:
        return self.valence.shape[0]

    @property
    def n_edges(self) -> int:
        return self.edge_verts.shape[0]

    def __call__(
        self, x: Float[Array, "V d"], edge_sharpness: Float[Array, " E"], vertex_sharpness: Float[Array, " V"]
    ) -> tuple[Float[Array, "V_child d"], Float[Array, " E_child"], Float[Array, " V_child"]]:
        tables = jax.lax.stop_gradient(self)
        dtype = x.dtype
        boundary = ~tables.interior
        s_edge = jnp.where(boundary, INFINITE_SHARPNESS, edge_sharpness)
        s_vertex = jnp.where(tables.sharpened, INFINITE_SHARPNESS, vertex_sharpness)
        child_edge = tables._child_edge_sharpness(s_edge)

        # Face points: means of the faces' vertices.
        face_points = jnp.einsum("fs,fsd->fd", tables.face_weights.astype(dtype), x[tables.face_verts])

        # Edge points: the midpoint blended with the smooth rule by b = s while the edge's child is smooth.
        crease = jnp.all(child_edge > 0.0, axis=1)
        blend = jnp.where(crease, 1.0, s_edge)  # unclamped, as OpenSubdiv (b <= 1 but with Chaikin)
        end = 0.5 * blend + (1.0 - blend) * tables.smooth_end.astype(dtype)
        face = (1.0 - blend) * tables.smooth_face.astype(dtype)
        ends = x[tables.edge_verts[:, 0]] + x[tables.edge_verts[:, 1]]
        beside = face_points[tables.edge_faces[:, 0]] + jnp.where(
            tables.interior[:, None], face_points[tables.edge_faces[:, 1]], 0.0
        )
        edge_points = end[:, None] * ends + face[:, None] * beside

        vertex_points = tables._vertex_points(x, face_points, s_edge, s_vertex, child_edge)
        child_points = jnp.concatenate([vertex_points, face_points, edge_points], axis=0)
        halves = jnp.concatenate([child_edge.reshape(-1), jnp.zeros((1,), child_edge.dtype)])
        child_edges = halves[tables.child_edge_source]
        n_new = face_points.shape[0] + edge_points.shape[0]
        child_vertices = jnp.concatenate([decay(vertex_sharpness), jnp.zeros((n_new,), vertex_sharpness.dtype)])
        return child_points, child_edges, child_vertices

    # ----------------------------------------------------------------------------------------- private

    def _incidence_mask(self) -> Bool[Array, "V K"]:
        return jnp.arange(self.vertex_edges.shape[1])[None, :] < self.valence[:, None]

    def _child_edge_sharpness(self, s_edge: Float[Array, " E"]) -> Float[Array, "E 2"]:
        """Sharpness of each edge's half at end `j` (`rules.child_edge_sharpness` on arrays)."""
        uniform = jnp.broadcast_to(decay(s_edge)[:, None], (s_edge.shape[0], 2))
        if not self.chaikin:
            return uniform
        mask = self._incidence_mask()
        semi = (s_edge > 0.0) & (s_edge < INFINITE_SHARPNESS)
        semi_at = mask & semi[self.vertex_edges]
        total = jnp.sum(jnp.where(semi_at, s_edge[self.vertex_edges], 0.0), axis=1)
        count = jnp.sum(semi_at, axis=1)
        others = count[self.edge_verts] - 1  # (E, 2)
        mine = s_edge[:, None]
        mean_others = jnp.where(others > 0, (total[self.edge_verts] - mine) / jnp.maximum(others, 1), 0.0)
        chaikin = 0.75 * mine + 0.25 * mean_others - 1.0
        blended = jnp.where(chaikin > 0.0, chaikin, 0.0)
        return jnp.where(semi[:, None] & (others > 0), blended, uniform)

    def _vertex_points(self, x, face_points, s_edge, s_vertex, child_edge):
        """Vertex points: the parent and child rules, blended by the transition weight."""
        dtype = x.dtype
        mask = self._incidence_mask()
        parent = jnp.where(mask, s_edge[self.vertex_edges], 0.0)
        child = jnp.where(mask, child_edge.reshape(-1)[2 * self.vertex_edges + self.vertex_ends], 0.0)
        weights = self._vertex_weights(s_vertex, s_vertex > 0.0, parent, parent > 0.0, child)
        smooth, self_weight, neighbour_weight = (
            w + z for w, z in zip(weights, self._zero_side_terms(s_vertex, parent, child))
        )

        other = self.edge_verts[self.vertex_edges, 1 - self.vertex_ends]
        neighbours = x[other]  # (V, K, d)
        n = jnp.maximum(self.valence, 1).astype(dtype)[:, None]
        ring = jnp.sum(jnp.where(mask[:, :, None], neighbours, 0.0), axis=1)
        face_mask = jnp.arange(self.vertex_faces.shape[1])[None, :] < self.n_faces[:, None]
        ring = ring + jnp.sum(jnp.where(face_mask[:, :, None], face_points[self.vertex_faces], 0.0), axis=1)
        smooth_rule = ((n - 2.0) * x + ring / n) / n
        creases = jnp.einsum("vk,vkd->vd", neighbour_weight.astype(dtype), neighbours)
        return smooth[:, None].astype(dtype) * smooth_rule + self_weight[:, None].astype(dtype) * x + creases

    def _zero_side_terms(self, s_vertex, parent, child):
        """Weight terms of value zero whose derivatives are the positive side's at zero sharpness.

        At `s = 0` a vertex or an edge is smooth (the values), but the derivative in its sharpness is taken
        from `s > 0`, where the vertex (or the edge at it) counts as sharp and the new rule is blended in by
        the transition weight, whose slope is `1 / (count + 1)` (one more decaying sharpness in the mean);
        so a fit can start from zero sharpness. One sharpness at a time: the vertex's own, or each incident
        edge's (uniform decay: its child stays smooth).
        """
        s_v, s_parent, s_child = jax.lax.stop_gradient((s_vertex, parent, child))
        mask = self._incidence_mask()
        sharp = s_parent > 0.0
        child_vertex = decay(s_v)
        child_rule = _rule(child_vertex > 0.0, jnp.sum(s_child > 0.0, axis=1))
        vertex_decays = (s_v > 0.0) & (child_vertex <= 0.0)
        edge_decays = sharp & (s_child <= 0.0)
        total = jnp.where(vertex_decays, s_v, 0.0) + jnp.sum(jnp.where(edge_decays, s_parent, 0.0), axis=1)
        count = vertex_decays.astype(jnp.int32) + jnp.sum(edge_decays, axis=1) + 1
        slope = jnp.where((total / count < 1.0) & (self.n_faces > 0), 1.0 / count, 0.0)

        live_vertex = slope * jnp.where(s_v == 0.0, s_vertex - s_v, 0.0)  # value 0, derivative d s_vertex
        live_edges = slope[:, None] * jnp.where(mask & (s_parent == 0.0), parent - s_parent, 0.0)  # (V, K)
        vertex_rule = jnp.full_like(child_rule, _CORNER)
        edge_rule = _rule(s_v > 0.0, jnp.sum(sharp, axis=1) + 1)
        out = [0.0, 0.0, 0.0]
        for rule, live in ((vertex_rule, live_vertex), (edge_rule, jnp.sum(live_edges, axis=1))):
            d_smooth, d_self, d_neighbour, d_crease = _transition_direction(rule, child_rule, sharp, s_child)
            out[0] = out[0] + live * d_smooth
            out[1] = out[1] + live * d_self
            out[2] = out[2] + live[:, None] * d_neighbour
        _, _, _, d_crease = _transition_direction(edge_rule, child_rule, sharp, s_child)
        out[2] = out[2] + 0.125 * d_crease[:, None] * live_edges  # the edge itself now pulls as a crease
        return tuple(out)

    def _vertex_weights(self, s_vertex, vertex_sharp, parent, parent_sharp, child):
        """`(smooth (V,), self (V,), neighbour (V, K))` weights of the vertex points (`refine`'s vertex masks),
        given which vertices and incident edges count as sharp, and the edges' sharpness in parent and child."""
        child_vertex = decay(s_vertex)
        parent_rule = _rule(vertex_sharp, jnp.sum(parent_sharp, axis=1))
        child_rule = _rule(child_vertex > 0.0, jnp.sum(child > 0.0, axis=1))
        vertex_decays = vertex_sharp & (child_vertex <= 0.0)
        edge_decays = parent_sharp & (child <= 0.0)
        total = jnp.where(vertex_decays, s_vertex, 0.0) + jnp.sum(jnp.where(edge_decays, parent, 0.0), axis=1)
        count = vertex_decays.astype(jnp.int32) + jnp.sum(edge_decays, axis=1)
        transition = jnp.where(count > 0, _clamp1(total / jnp.maximum(count, 1)), 0.0)

        parent_smooth = parent_rule <= _DART
        same = parent_rule == child_rule
        parent_weight = jnp.where(parent_smooth, 0.0, jnp.where(same, 1.0, transition))
        child_weight = jnp.where(parent_smooth | same, 0.0, 1.0 - transition)
        isolated = self.n_faces == 0
        smooth = jnp.where(parent_smooth, 1.0, jnp.where(child_rule <= _DART, child_weight, 0.0))
        smooth = jnp.where(isolated, 0.0, smooth)
        crease_parent = jnp.where(parent_rule == _CREASE, parent_weight, 0.0)
        crease_child = jnp.where(child_rule == _CREASE, child_weight, 0.0)
        corner = jnp.where(parent_rule == _CORNER, parent_weight, 0.0)
        corner = corner + jnp.where(child_rule == _CORNER, child_weight, 0.0)
        self_weight = jnp.where(isolated, 1.0, 0.75 * (crease_parent + crease_child) + corner)
        neighbour_weight = 0.125 * (
            jnp.where(parent_sharp, crease_parent[:, None], 0.0) + jnp.where(child > 0.0, crease_child[:, None], 0.0)
        )
        return smooth, self_weight, neighbour_weight


def _transition_direction(parent_rule, child_rule, parent_sharp, child):
    """Derivatives of the vertex weights `(smooth, self, neighbour (V, K), crease_parent)` with respect to the
    transition weight `t` (`parent rule * t + child rule * (1 - t)`), for the given rules."""
    blends = (parent_rule > _DART) & (parent_rule != child_rule)
    d_parent = jnp.where(blends, 1.0, 0.0)
    d_child = -d_parent
    d_smooth = jnp.where(child_rule <= _DART, d_child, 0.0)
    d_crease_parent = jnp.where(parent_rule == _CREASE, d_parent, 0.0)
    d_crease_child = jnp.where(child_rule == _CREASE, d_child, 0.0)
    d_corner = jnp.where(parent_rule == _CORNER, d_parent, 0.0) + jnp.where(child_rule == _CORNER, d_child, 0.0)
    d_self = 0.75 * (d_crease_parent + d_crease_child) + d_corner
    d_neighbour = 0.125 * (
        jnp.where(parent_sharp, d_crease_parent[:, None], 0.0) + jnp.where(child > 0.0, d_crease_child[:, None], 0.0)
    )
    return d_smooth, d_self, d_neighbour, d_crease_parent


def _smooth_edge_weights(mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """`(end, face)` weights `(E,)` of the smooth edge rule, with `triangle_rule="smooth"` (as `refine`)."""
    end, face = np.full(mesh.n_edges, 0.25), np.full(mesh.n_edges, 0.25)
    if mesh.triangle_rule == "smooth" and (mesh.face_sizes == 3).any():
        triangles = np.bincount(mesh.corner_edge, weights=mesh.face_sizes[mesh.corner_face] == 3,
                                minlength=mesh.n_edges)
        face = np.where(mesh.edge_n_faces == 2, 0.25 + 0.5 * (SMOOTH_TRIANGLE_FACE_WEIGHT - 0.25) * triangles, 0.25)
        end = 0.5 * (1.0 - 2.0 * face)
    return end, face


class SharpnessRefinement(eqx.Module):
    """`levels` levels of refinement whose stencil weights follow traced edge and vertex sharpness.

    Build it with `SharpnessRefinement.build(meshes)` from the meshes of a hierarchy (`ccjax.hierarchy(mesh,
    k).meshes`). Call it with control points `x (V, d)`, edge sharpness `(E,)` in `mesh.edges` order and
    vertex sharpness `(V,)`: it returns the level-`k` points, differentiable in all three.

    **Attributes:** `levels_` (one `SharpnessLevel` per level), `edge_tags (E,)` and `vertex_tags (V,)` (the
    cage's own sharpness, for the argument that is not given).
    """

    steps: tuple[SharpnessLevel, ...]
    edge_tags: Float[Array, " E"]
    vertex_tags: Float[Array, " V"]
    n_vertices: int = eqx.field(static=True)
    n_edges: int = eqx.field(static=True)

    @classmethod
    def build(cls, meshes) -> "SharpnessRefinement":
        """From the meshes of levels `0..k` of a hierarchy (host)."""
        steps = tuple(SharpnessLevel.build(parent, child) for parent, child in zip(meshes[:-1], meshes[1:]))
        base = meshes[0]
        return cls(steps, jnp.asarray(base.edge_sharpness), jnp.asarray(base.vertex_sharpness), base.n_vertices,
                   base.n_edges)

    @property
    def levels(self) -> int:
        return len(self.steps)

    def __call__(
        self, x: Float[Array, "V d"], edge_sharpness: Float[Array, " E"], vertex_sharpness: Float[Array, " V"]
    ) -> Float[Array, "V_k d"]:
        s_edge = jnp.where(edge_sharpness < 0.0, 0.0, edge_sharpness)
        s_vertex = jnp.where(vertex_sharpness < 0.0, 0.0, vertex_sharpness)
        for step in self.steps:
            x, s_edge, s_vertex = step(x, s_edge, s_vertex)
        return x
