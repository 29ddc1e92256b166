"""Crease rules of Catmull-Clark subdivision as OpenSubdiv's `Sdc` defines them, in vectorised numpy.

Sharpness `s` is a float per edge or vertex: `s <= 0` smooth, `0 < s < 10` semi-sharp, `s >= 10` infinitely
sharp (`INFINITE_SHARPNESS`). Every function here works on whole arrays of edges, vertices or vertex-edge
incidences and knows nothing about meshes beyond the index arrays it is given (no JAX).

- **Vertex rules** (`Rule`, `vertex_rules`): a vertex with sharpness `> 0` or more than two sharp incident edges
  is a `CORNER` (it stays put), exactly two sharp edges make a `CREASE` (`(a + 6 v + b) / 8` along them), one
  a `DART` and none `SMOOTH` (both use the smooth mask).
- **Sharpness decay** (`decrement_sharpness`, `child_edge_sharpness`): uniform creasing gives each child
  `s - 1` (0 once `s <= 1`; infinite stays infinite). Chaikin creasing gives the child of edge `e` at its end
  `v` `(3/4 s_e + 1/4 mean(other semi-sharp edges at v)) - 1`, or uniform decay when `e` is the only
  semi-sharp edge there. Vertex sharpness always decays uniformly.
- **Transitions** (`fractional_weights`): when a vertex's rule changes between the parent and the child (a
  sharpness decayed to zero), its point blends the parent-rule mask (weight `w`) with the child-rule mask
  (`1 - w`), `w` the mean of the parent sharpnesses that decayed to zero, clamped to 1.
"""

import enum

import numpy as np

from .._topology.tags import INFINITE_SHARPNESS

__all__ = [
    "INFINITE_SHARPNESS",
    "Rule",
    "child_edge_sharpness",
    "decrement_sharpness",
    "fractional_weights",
    "incidences",
    "vertex_rules",
]



class Rule(enum.IntFlag):
    """OpenSubdiv's `Sdc::Crease::Rule` bits (values as in OpenSubdiv)."""

    SMOOTH = 1
    DART = 2
    CREASE = 4
    CORNER = 8


def incidences(edges: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertex-edge incidences of `edges (E, 2)`: incidence `2 e + j` is edge `e` seen from its end `j`.

    **Returns:** `(vertex, other, edge)`, each `(2 E,)` int64: the end vertex, the opposite end, the edge.
    """
    edges = np.asarray(edges, dtype=np.int64)
    return edges.reshape(-1), edges[:, ::-1].reshape(-1), np.repeat(np.arange(len(edges)), 2)


def decrement_sharpness(sharpness: np.ndarray) -> np.ndarray:
    """Uniform decay (`Sdc::Crease::SubdivideUniformSharpness`): `s - 1`, 0 for `s <= 1`, infinite stays."""
    s = np.asarray(sharpness, dtype=np.float64)
    return np.where(s >= INFINITE_SHARPNESS, INFINITE_SHARPNESS, np.where(s > 1.0, s - 1.0, 0.0))


def vertex_rules(vertex_sharpness: np.ndarray, sharp_edge_count: np.ndarray) -> np.ndarray:
    """`(V,)` uint8 `Rule` values from each vertex's sharpness and its number of sharp incident edges."""
    count = np.minimum(np.asarray(sharp_edge_count, dtype=np.int64), 3)
    rule = np.array([Rule.SMOOTH, Rule.DART, Rule.CREASE, Rule.CORNER], dtype=np.uint8)[count]
    return np.where(np.asarray(vertex_sharpness) > 0.0, np.uint8(Rule.CORNER), rule)


def child_edge_sharpness(
    edge_sharpness: np.ndarray, edges: np.ndarray, n_vertices: int, method: str = "uniform"
) -> np.ndarray:
    """Sharpness of the two child edges of every edge.

    **Arguments:** `edge_sharpness (E,)`, `edges (E, 2)`, `n_vertices`, `method` `"uniform"` or `"chaikin"`.

    **Returns:** `(E, 2)` float64: entry `[e, j]` is the sharpness of the half of edge `e` at its end
    `edges[e, j]` (OpenSubdiv's `SubdivideEdgeSharpnessAtVertex`).
    """
    s = np.asarray(edge_sharpness, dtype=np.float64)
    uniform = np.repeat(decrement_sharpness(s)[:, None], 2, axis=1)
    if method == "uniform":
        return uniform
    if method != "chaikin":
        raise ValueError(f"crease method must be 'uniform' or 'chaikin', got {method!r}")
    vertex, _, edge = incidences(edges)
    semi = (s > 0.0) & (s < INFINITE_SHARPNESS)
    semi_inc = semi[edge]
    total = np.bincount(vertex, weights=np.where(semi_inc, s[edge], 0.0), minlength=n_vertices)
    count = np.bincount(vertex, weights=semi_inc, minlength=n_vertices)
    others = count[vertex] - 1.0
    mine = s[edge]
    mean_others = np.where(others > 0, (total[vertex] - mine) / np.maximum(others, 1.0), 0.0)
    chaikin = 0.75 * mine + 0.25 * mean_others - 1.0
    blended = np.where(semi_inc & (others > 0), np.where(chaikin > 0.0, chaikin, 0.0), uniform.reshape(-1))
    return blended.reshape(-1, 2)


def fractional_weights(
    parent_vertex_sharpness: np.ndarray,
    child_vertex_sharpness: np.ndarray,
    incidence_vertex: np.ndarray,
    parent_incidence_sharpness: np.ndarray,
    child_incidence_sharpness: np.ndarray,
) -> np.ndarray:
    """`(V,)` transition weights (`Sdc::Crease::ComputeFractionalWeightAtVertex`).

    The mean of the parent sharpnesses (the vertex's own and its incident edges') that are sharp in the
    parent and smooth in the child, clamped to 1; 0 where nothing decayed to zero. Incidences are given as
    parallel `(k,)` arrays: the vertex, the parent edge's sharpness and its child edge's sharpness there.
    """
    n = len(parent_vertex_sharpness)
    pv, cv = np.asarray(parent_vertex_sharpness), np.asarray(child_vertex_sharpness)
    pe, ce = np.asarray(parent_incidence_sharpness), np.asarray(child_incidence_sharpness)
    vertex_decays = (pv > 0.0) & (cv <= 0.0)
    edge_decays = (pe > 0.0) & (ce <= 0.0)
    total = np.where(vertex_decays, pv, 0.0) + np.bincount(
        incidence_vertex, weights=np.where(edge_decays, pe, 0.0), minlength=n
    )
    count = vertex_decays + np.bincount(incidence_vertex, weights=edge_decays, minlength=n)
    return np.where(count > 0, np.minimum(total / np.maximum(count, 1), 1.0), 0.0)
