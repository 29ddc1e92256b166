"""Catmull-Clark limit masks at vertices: limit positions, two tangents and normals (OpenSubdiv's Sdc masks).

`limit_masks(mesh)` returns three `(n_vertices, n_vertices)` scipy matrices (position, first tangent, second
tangent) for the vertices of `mesh`; `limit_operator(mesh, levels=k)` composes them with `k` levels of
refinement into `StencilOperator`s from the control points of the base mesh (the analogue of OpenSubdiv's
`Far::LimitStencilTable`).

Rules (from OpenSubdiv's `Sdc::Scheme<SCHEME_CATMARK>`, reimplemented vectorised):

- interior vertex of valence `n >= 3` whose faces are all quads: position
  `(n^2 P + 4 sum(edge neighbours) + sum(face-diagonal neighbours)) / (n (n + 5))`; tangents from the
  eigenvector masks: `t1 = sum_i 4 cos(i theta) e_i + (cos(i theta) + cos((i+1) theta)) / (4 lambda - 1) d_i`,
  `theta = 2 pi / n`, `lambda` the subdominant eigenvalue, `t2` the same mask rotated by one edge.
  **Scale:** ccjax divides OpenSubdiv's smooth tangent masks by 12, so that at a regular vertex `t1`, `t2`
  are exactly the partial derivatives of the limit surface with respect to the parameters of the level-`k`
  face (the face of the vertex's first corner, `t1` along its outgoing edge, `t2` along its incoming edge);
  at an extraordinary vertex only their directions (and the normal) are meaningful.
- smooth boundary vertex with `k >= 2` faces (or one face with `boundary="edge_only"`): position
  `(a + 4 P + b) / 6` along the boundary; `t1 = (a - b) / 2` along the boundary (`a` the neighbour across
  the leading boundary edge), `t2` across the boundary into the surface (the B-spline cross derivative for
  `k = 2`, Biermann et al.'s mask for `k > 2`, `3a + 3b - 6P` for one face): OpenSubdiv's
  `assignCreaseLimitTangentMasks` with its scale. Biermann's mask is not an eigenvector of Catmull-Clark's
  own boundary rules, so for `k >= 3` the mask normal deviates from the exact limit normal (by up to ~2
  degrees on OpenSubdiv's test shapes; `LimitEvaluator` is exact there); for `k >= 5` two cross-boundary
  eigenvalues exceed the boundary's 1/2 and the surface has no tangent plane containing the boundary
  tangent, so any normal there is a convention.
- corner (one face with `boundary="edge_and_corner"`, or an interior vertex with only two faces): the
  vertex itself; tangents along its two edges (`e_0 - P`, `e_1 - P`).
- isolated vertices: the vertex itself, zero tangents (and a zero normal).
- holes and `boundary="none"` do not change any rule (they only remove faces from the surface; `"none"`
  refines as `"edge_only"`); creases and sharp corners raise `NotImplementedError` for now.

Edge order: edge 0 of a vertex is the outgoing edge of its first corner in `mesh.vertex_corners` (for a
boundary vertex: the boundary edge whose face lies counter-clockwise of it), the others follow
counter-clockwise, so `normal = t1 x t2` points outward for counter-clockwise faces.

Non-quad faces (only at level 0): the masks above assume quads around the vertex. OpenSubdiv applies its
limit masks on refined levels only, where every face is a quad; likewise ccjax computes the exact limit of
a vertex with a non-quad face in its ring as the masks at level 1 composed with one refinement (vertex `i`
keeps index `i`), which is exact.
"""

import numpy as np
import scipy.sparse as sp
from jaxtyping import Float, Int

from .._refinement.refine import refine
from .._topology.mesh import Mesh

__all__ = ["limit_masks", "reject_sharp_tags", "subdominant_eigenvalue"]


def subdominant_eigenvalue(valence: Int[np.ndarray, "*batch"]) -> Float[np.ndarray, "*batch"]:
    """Catmull-Clark's subdominant eigenvalue at an interior vertex of valence `n` (1/2 for `n = 4`).

    **Arguments:** `valence`, the numbers of faces (or edges) of interior vertices.

    **Returns:** the eigenvalues, float64, shaped like `valence`.
    """
    n = np.asarray(valence, dtype=np.float64)
    theta = 2.0 * np.pi / np.maximum(n, 1.0)
    return (5.0 + np.cos(theta) + np.cos(theta / 2.0) * np.sqrt(2.0 * (9.0 + np.cos(theta)))) / 16.0


def _ccw_ring(mesh: Mesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each vertex's corners in counter-clockwise order (face `i` between edges `i` and `i + 1`).

    **Returns:** `(corner, vertex, position)`, all `(n_corners,)`: `mesh.vertex_corners` reordered so that
    a vertex's corners run counter-clockwise starting from the corner whose outgoing edge is edge 0.
    """
    offsets = mesh.vertex_corner_offsets
    counts = np.diff(offsets)
    vertex = np.repeat(np.arange(mesh.n_vertices), counts)
    rank = np.arange(mesh.n_corners) - offsets[vertex]
    n = counts[vertex]
    # vertex_corners run clockwise (each corner's outgoing edge leads to the next face); reverse them.
    # Interior rings keep their first corner first; boundary rings start at the last corner, whose
    # outgoing edge is the leading boundary edge.
    boundary = mesh.is_boundary_vertex[vertex]
    ccw_rank = np.where(boundary, n - 1 - rank, (n - rank) % np.maximum(n, 1))
    corner = np.empty(mesh.n_corners, dtype=np.int64)
    corner[offsets[vertex] + ccw_rank] = mesh.vertex_corners
    return corner, vertex, rank


def limit_masks(mesh: Mesh) -> tuple[sp.csr_array, sp.csr_array, sp.csr_array]:
    """Limit position and tangent masks at the vertices of `mesh`.

    **Arguments:** `mesh`, without creases or sharp corners (`NotImplementedError` otherwise).

    **Returns:** `(position, tangent1, tangent2)`, each an `(n_vertices, n_vertices)` CSR matrix (float64)
    applied to the vertex positions of `mesh` itself. See the module docstring for the rules.
    """
    reject_sharp_tags(mesh)
    if (mesh.face_sizes != 4).any():
        child, stencils = refine(mesh)
        masks = limit_masks(child)
        return tuple(sp.csr_array(m[: mesh.n_vertices] @ stencils) for m in masks)
    return _quad_limit_masks(mesh)


def reject_sharp_tags(mesh: Mesh, what: str = "limit masks") -> None:
    """Raises `NotImplementedError` naming the sharp edges and vertices, which `what` cannot handle yet.

    **Arguments:** `mesh`; `what`, the feature named in the message.
    """
    sharp = np.flatnonzero(mesh.edge_sharpness > 0)
    corners = np.flatnonzero(mesh.vertex_sharpness > 0)
    if sharp.size or corners.size:
        raise NotImplementedError(
            f"{what} at creases and sharp corners are not supported yet: "
            f"{sharp.size} sharp edge(s) (e.g. {mesh.edges[sharp[:5]].tolist()}), "
            f"{corners.size} sharp vertex/vertices (e.g. {corners[:5].tolist()})"
        )


def _quad_limit_masks(mesh: Mesh) -> tuple[sp.csr_array, sp.csr_array, sp.csr_array]:
    """Limit masks for a mesh whose faces are all quads."""
    corner, vertex, _ = _ccw_ring(mesh)
    offsets = mesh.vertex_corner_offsets
    n_faces = np.diff(offsets)
    nv = mesh.n_vertices
    # Position in the CCW ring of each entry of `corner`.
    i = np.arange(mesh.n_corners) - offsets[vertex]
    n = n_faces[vertex].astype(np.float64)
    edge_nb = mesh.face_verts[mesh.corner_next[corner]]  # edge i
    diag_nb = mesh.face_verts[mesh.corner_next[mesh.corner_next[corner]]]  # face i (opposite vertex)
    trail_nb = mesh.face_verts[mesh.corner_prev[corner]]  # edge i + 1

    boundary_v = mesh.is_boundary_vertex
    used = n_faces > 0
    corner_rule = used & (
        (boundary_v & (n_faces == 1) & (mesh.boundary == "edge_and_corner")) | (~boundary_v & (n_faces == 2))
    )
    smooth = used & ~boundary_v & (n_faces >= 3)
    crease = used & boundary_v & ~corner_rule

    rows, cols, wp, wt1, wt2 = [], [], [], [], []

    def add(r, c, p, t1, t2):
        rows.append(r)
        cols.append(c)
        wp.append(np.broadcast_to(p, r.shape))
        wt1.append(np.broadcast_to(t1, r.shape))
        wt2.append(np.broadcast_to(t2, r.shape))

    # --- smooth interior vertices
    s = smooth[vertex]
    vs, ns, i_s = vertex[s], n[s], i[s]
    theta = 2.0 * np.pi / ns
    lam = subdominant_eigenvalue(ns)
    cos_i, cos_i1 = np.cos(i_s * theta), np.cos((i_s + 1) * theta)
    # Rotating t1 by one edge: t2's weight at edge i is t1's at edge i - 1.
    cos_m, cos_m1 = np.cos((i_s - 1) * theta), np.cos(i_s * theta)
    face_scale = 1.0 / (4.0 * lam - 1.0)
    add(vs, edge_nb[s], 4.0 / (ns * (ns + 5.0)), 4.0 * cos_i / 12.0, 4.0 * cos_m / 12.0)
    add(vs, diag_nb[s], 1.0 / (ns * (ns + 5.0)), face_scale * (cos_i + cos_i1) / 12.0,
        face_scale * (cos_m + cos_m1) / 12.0)
    vsm = np.flatnonzero(smooth)
    add(vsm, vsm, n_faces[vsm] / (n_faces[vsm] + 5.0), 0.0, 0.0)

    # --- smooth boundary (crease) vertices: faces 0..k-1, edges 0..k (edge k = trailing boundary edge)
    c = crease[vertex]
    vc, kc, ic = vertex[c], n[c], i[c]
    first = ic == 0
    last = ic == kc - 1
    lead, trail = edge_nb[c][first], trail_nb[c][last]
    vcf, vcl = vc[first], vc[last]  # same vertices, one entry each
    add(vcf, lead, 1.0 / 6.0, 0.5, 0.0)
    add(vcl, trail, 1.0 / 6.0, -0.5, 0.0)
    add(vcf, vcf, 2.0 / 3.0, 0.0, 0.0)
    # Cross-boundary tangent t2.
    regular = kc == 2
    irregular = kc >= 3
    single = kc == 1
    # k = 2: B-spline cross derivative.
    r1 = regular & first
    add(vc[r1], vc[r1], 0.0, 0.0, -4.0 / 6.0)
    add(vc[r1], edge_nb[c][r1], 0.0, 0.0, -1.0 / 6.0)  # edge 0
    add(vc[r1], trail_nb[c][r1], 0.0, 0.0, 4.0 / 6.0)  # edge 1 (interior)
    add(vc[r1], diag_nb[c][r1], 0.0, 0.0, 1.0 / 6.0)  # face 0
    r2 = regular & last
    add(vc[r2], trail_nb[c][r2], 0.0, 0.0, -1.0 / 6.0)  # edge 2
    add(vc[r2], diag_nb[c][r2], 0.0, 0.0, 1.0 / 6.0)  # face 1
    # k >= 3: Biermann et al.
    kk = kc
    th = np.pi / np.maximum(kk, 1.0)
    denom = 1.0 / (kk * (3.0 + np.cos(th)))
    big_r = (np.cos(th) + 1.0) / np.sin(th)
    sin_i, sin_i1 = np.sin(ic * th), np.sin((ic + 1) * th)
    add(vc[irregular], edge_nb[c][irregular], 0.0, 0.0,
        np.where(first, -big_r * (1.0 + 2.0 * np.cos(th)), 4.0 * sin_i)[irregular] * denom[irregular])
    add(vc[irregular], diag_nb[c][irregular], 0.0, 0.0,
        np.where(first, np.sin(th), sin_i + sin_i1)[irregular] * denom[irregular])
    il = irregular & last
    add(vc[il], trail_nb[c][il], 0.0, 0.0, (-big_r * (1.0 + 2.0 * np.cos(th)) * denom)[il])
    i0 = irregular & first
    add(vc[i0], vc[i0], 0.0, 0.0, (4.0 * big_r * (np.cos(th) - 1.0) * denom)[i0])
    # k = 1 (edge_only): 3 a + 3 b - 6 P.
    add(vc[single], edge_nb[c][single], 0.0, 0.0, 3.0)
    add(vc[single], trail_nb[c][single], 0.0, 0.0, 3.0)
    add(vc[single], vc[single], 0.0, 0.0, -6.0)

    # --- corners: the vertex itself, tangents along its two edges
    k = corner_rule[vertex] & (i == 0)
    vk = vertex[k]
    add(vk, vk, 1.0, -1.0, -1.0)
    add(vk, edge_nb[k], 0.0, 1.0, 0.0)
    add(vk, trail_nb[k], 0.0, 0.0, 1.0)

    # --- isolated vertices
    iso = np.flatnonzero(~used)
    add(iso, iso, 1.0, 0.0, 0.0)

    r = np.concatenate(rows)
    cc = np.concatenate(cols)

    def build(w):
        m = sp.csr_array((np.concatenate(w).astype(np.float64), (r, cc)), shape=(nv, nv))
        m.sum_duplicates()
        m.eliminate_zeros()
        return m

    return build(wp), build(wt1), build(wt2)
