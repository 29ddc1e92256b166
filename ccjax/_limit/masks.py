"""Catmull-Clark limit masks at vertices: limit positions, two tangents and normals, exact for every vertex.

`limit_masks(mesh)` returns three `(n_vertices, n_vertices)` scipy matrices (position, first tangent, second
tangent) for the vertices of `mesh`; `limit_operator(mesh, levels=k)` composes them with `k` levels of
refinement into `StencilOperator`s from the control points of the base mesh (the analogue of OpenSubdiv's
`Far::LimitStencilTable`).

**Stationary vertices** (their own sharpness and that of their edges is 0 or infinite, so the rules around
them never change; `Rule`s as OpenSubdiv's `Sdc::Crease`, boundary edges infinitely sharp):

- smooth vertex of valence `n >= 3` (all faces quads): position
  `(n^2 P + 4 sum(edge neighbours) + sum(face-diagonal neighbours)) / (n (n + 5))`; tangents from the
  eigenvector masks: `t1 = sum_i 4 cos(i theta) e_i + (cos(i theta) + cos((i+1) theta)) / (4 lambda - 1) d_i`,
  `theta = 2 pi / n`, `lambda` the subdominant eigenvalue, `t2` the same mask rotated by one edge.
  **Scale:** ccjax divides OpenSubdiv's smooth tangent masks by 12, so that at a regular vertex `t1`, `t2`
  are exactly the partial derivatives of the limit surface with respect to the parameters of the level-`k`
  face (the face of the vertex's first corner, `t1` along its outgoing edge, `t2` along its incoming edge);
  at an extraordinary vertex only their directions (and the normal) are meaningful.
- crease vertex (two sharp edges: a smooth boundary vertex, or an interior vertex on an infinitely sharp
  crease): position `(a + 4 P + b) / 6` along the crease (the crease is the cubic B-spline of its vertices);
  `t1 = (a - b) / 2` along it (`a` the neighbour across the leading sharp edge), `t2` across it into the
  sector of faces between the two sharp edges that holds the vertex's first corner (the B-spline cross
  derivative for 2 faces, Biermann et al.'s mask for 3 or more, `3a + 3b - 6P` for one face):
  OpenSubdiv's `assignCreaseLimitTangentMasks` with its scale. Biermann's mask is not an eigenvector of
  Catmull-Clark's own crease rules, so for 3 or more faces the mask normal deviates from the exact limit
  normal (by up to ~2 degrees on OpenSubdiv's test shapes; `LimitEvaluator` is exact there); for 5 or more
  faces two cross eigenvalues exceed the crease's 1/2 and the surface has no tangent plane containing the
  crease tangent, so any normal there is a convention.
- corner (three or more sharp edges, a sharp vertex, or one face at a boundary with
  `boundary="edge_and_corner"`): the vertex itself; tangents along the two sharp edges bounding the sector of
  its first corner (`e_lead - P`, `e_trail - P`; edges 0 and 1 when it has fewer than two sharp edges).
- dart (one sharp edge) and smooth vertex of valence 2: the left eigenvectors of the vertex's own local
  subdivision matrix (its one-ring to its child's one-ring, read off `ccjax.refine` on a disk of quads): the
  position is the eigenvector of the eigenvalue 1, the tangents those of the two largest eigenvalues below
  it (oriented so that `t1 x t2` points outward; directions only). OpenSubdiv uses the smooth mask at darts
  and the corner mask at valence 2, which are not limit points of Catmull-Clark's rules there (they differ
  by a few percent of the ring's size). At valence 2 the subdominant eigenvalue 1/4 is triple: there is no
  tangent plane, and the tangents are the corner ones (`e_0 - P`, `e_1 - P`).
- isolated vertices: the vertex itself, zero tangents (and a zero normal).
- holes and `boundary="none"` do not change any rule (they only remove faces from the surface; `"none"`
  refines as `"edge_only"`).

**Other vertices** (a semi-sharp vertex or edge, whose sharpness decays by one per level, Chaikin creasing
included): the masks of the same vertex after refining until it is stationary (at most 10 levels, a vertex
keeps its index as it is refined), composed with those levels' stencils; only the faces around these
vertices are refined (`regions.refine_region`), so this stays cheap. Non-quad faces (only at level 0): the
exact limit of a vertex with a non-quad face in its ring is the masks at level 1 composed with one refinement,
as OpenSubdiv, which applies its limit masks on refined levels only.

Edge order: edge 0 of a vertex is the outgoing edge of its first corner in `mesh.vertex_corners` (for a
boundary vertex: the boundary edge whose face lies counter-clockwise of it), the others follow
counter-clockwise, so `normal = t1 x t2` points outward for counter-clockwise faces.
"""

import functools

import numpy as np
import scipy.sparse as sp
from jaxtyping import Float, Int

from .._refinement.refine import refine
from .._refinement.rules import Rule
from .._topology.mesh import Mesh
from .patches import classify_corners, sharp_edges
from .regions import faces_touching, refine_region, scatter_max, scatter_min
from .stam import invariant_pair

__all__ = ["limit_masks", "subdominant_eigenvalue", "vertex_limit_masks"]


def subdominant_eigenvalue(valence: Int[np.ndarray, "*batch"]) -> Float[np.ndarray, "*batch"]:
    """Catmull-Clark's subdominant eigenvalue at an interior vertex of valence `n` (1/2 for `n = 4`).

    **Arguments:** `valence`, the numbers of faces (or edges) of interior vertices.

    **Returns:** the eigenvalues, float64, shaped like `valence`.
    """
    n = np.asarray(valence, dtype=np.float64)
    theta = 2.0 * np.pi / np.maximum(n, 1.0)
    return (5.0 + np.cos(theta) + np.cos(theta / 2.0) * np.sqrt(2.0 * (9.0 + np.cos(theta)))) / 16.0


def limit_masks(mesh: Mesh) -> tuple[sp.csr_array, sp.csr_array, sp.csr_array]:
    """Limit position and tangent masks at the vertices of `mesh`.

    **Arguments:** `mesh`, any cage `ccjax.refine` accepts.

    **Returns:** `(position, tangent1, tangent2)`, each an `(n_vertices, n_vertices)` CSR matrix (float64)
    applied to the vertex positions of `mesh` itself. See the module docstring for the rules.
    """
    return vertex_limit_masks(mesh, np.arange(mesh.n_vertices))


def vertex_limit_masks(
    mesh: Mesh, vertices: Int[np.ndarray, " k"]
) -> tuple[sp.csr_array, sp.csr_array, sp.csr_array]:
    """Limit position and tangent masks at some vertices of `mesh` (`limit_masks`'s rows `vertices`).

    `mesh` may be a partial mesh (`regions`) that is exact around the faces of `vertices`.

    **Returns:** three `(k, n_vertices)` CSR matrices.
    """
    vertices = np.asarray(vertices, dtype=np.int64)
    ring_faces = np.zeros(mesh.n_vertices, dtype=bool)
    ring_faces[vertices] = True
    faces = faces_touching(mesh, ring_faces)
    if (mesh.face_sizes[faces] != 4).any():
        child, stencils = refine(mesh)
        return tuple(sp.csr_array(m @ stencils) for m in vertex_limit_masks(child, vertices))
    classes = classify_corners(mesh)
    stationary = classes.stationary[vertices]
    direct = np.flatnonzero(stationary)
    masks = _stationary_masks(mesh, classes, vertices[direct])
    deferred = np.flatnonzero(~stationary)
    if deferred.size:
        # Refine around the vertices until they are stationary (vertex points keep their index).
        around = np.zeros(mesh.n_vertices, dtype=bool)
        around[vertices[deferred]] = True
        region = refine_region(mesh, np.flatnonzero(faces_touching(mesh, around)))
        kept = np.searchsorted(region.vertices, vertices[deferred])  # vertex points keep their ids
        masks_later = [sp.csr_array(m @ region.stencils) for m in vertex_limit_masks(region.mesh, kept)]
    result = []
    for c in range(3):
        rows = sp.vstack([masks[c]] + ([masks_later[c]] if deferred.size else []), format="csr")
        order = np.concatenate([direct, deferred])
        inverse = np.empty(len(order), dtype=np.int64)
        inverse[order] = np.arange(len(order))
        result.append(sp.csr_array(rows[inverse]))
    return tuple(result)


def _stationary_masks(mesh: Mesh, classes, vertices: np.ndarray):
    """`(position, tangent1, tangent2)` CSR rows `(k, n_vertices)` of stationary vertices of an all-quad mesh."""
    nv = mesh.n_vertices
    k = len(vertices)
    rows, cols, wp, wt1, wt2 = [], [], [], [], []

    def add(r, c, p, t1, t2):
        rows.append(r)
        cols.append(c)
        wp.append(np.broadcast_to(p, r.shape))
        wt1.append(np.broadcast_to(t1, r.shape))
        wt2.append(np.broadcast_to(t2, r.shape))

    ring = _Rings(mesh, classes, vertices)
    rule = classes.rule[vertices]
    n_faces = mesh.vertex_n_faces[vertices]
    isolated = n_faces == 0
    smooth = (rule == Rule.SMOOTH) & (n_faces >= 3)
    crease = (rule == Rule.CREASE) & ~isolated
    corner = (rule == Rule.CORNER) & ~isolated
    eigen = ((rule == Rule.DART) | ((rule == Rule.SMOOTH) & (n_faces == 2))) & ~isolated

    # --- smooth vertices
    e = ring.entries(smooth)
    vs, ns, i_s = e.row, e.n.astype(np.float64), e.i
    theta = 2.0 * np.pi / ns
    lam = subdominant_eigenvalue(ns)
    cos_i, cos_i1 = np.cos(i_s * theta), np.cos((i_s + 1) * theta)
    # Rotating t1 by one edge: t2's weight at edge i is t1's at edge i - 1.
    cos_m, cos_m1 = np.cos((i_s - 1) * theta), np.cos(i_s * theta)
    face_scale = 1.0 / (4.0 * lam - 1.0)
    add(vs, e.edge, 4.0 / (ns * (ns + 5.0)), 4.0 * cos_i / 12.0, 4.0 * cos_m / 12.0)
    add(vs, e.diag, 1.0 / (ns * (ns + 5.0)), face_scale * (cos_i + cos_i1) / 12.0,
        face_scale * (cos_m + cos_m1) / 12.0)
    sm = np.flatnonzero(smooth)
    add(sm, vertices[sm], n_faces[sm] / (n_faces[sm] + 5.0), 0.0, 0.0)

    # --- crease vertices: the sector's faces 0..k-1, edges 0..k (edges 0 and k sharp)
    e = ring.entries(crease)
    vc, kc, ic = e.row, e.n.astype(np.float64), e.i
    first = ic == 0
    last = ic == kc - 1
    lead, trail = e.edge[first], e.trail[last]
    vcf, vcl = vc[first], vc[last]  # same vertices, one entry each
    add(vcf, lead, 1.0 / 6.0, 0.5, 0.0)
    add(vcl, trail, 1.0 / 6.0, -0.5, 0.0)
    add(vcf, vertices[vcf], 2.0 / 3.0, 0.0, 0.0)
    own = vertices[vc]
    # Cross-crease tangent t2.
    regular = kc == 2
    irregular = kc >= 3
    single = kc == 1
    # k = 2: B-spline cross derivative.
    r1 = regular & first
    add(vc[r1], own[r1], 0.0, 0.0, -4.0 / 6.0)
    add(vc[r1], e.edge[r1], 0.0, 0.0, -1.0 / 6.0)  # edge 0
    add(vc[r1], e.trail[r1], 0.0, 0.0, 4.0 / 6.0)  # edge 1 (interior)
    add(vc[r1], e.diag[r1], 0.0, 0.0, 1.0 / 6.0)  # face 0
    r2 = regular & last
    add(vc[r2], e.trail[r2], 0.0, 0.0, -1.0 / 6.0)  # edge 2
    add(vc[r2], e.diag[r2], 0.0, 0.0, 1.0 / 6.0)  # face 1
    # k >= 3: Biermann et al.
    th = np.pi / np.maximum(kc, 1.0)
    denom = 1.0 / (kc * (3.0 + np.cos(th)))
    big_r = (np.cos(th) + 1.0) / np.sin(th)
    sin_i, sin_i1 = np.sin(ic * th), np.sin((ic + 1) * th)
    add(vc[irregular], e.edge[irregular], 0.0, 0.0,
        np.where(first, -big_r * (1.0 + 2.0 * np.cos(th)), 4.0 * sin_i)[irregular] * denom[irregular])
    add(vc[irregular], e.diag[irregular], 0.0, 0.0,
        np.where(first, np.sin(th), sin_i + sin_i1)[irregular] * denom[irregular])
    il = irregular & last
    add(vc[il], e.trail[il], 0.0, 0.0, (-big_r * (1.0 + 2.0 * np.cos(th)) * denom)[il])
    i0 = irregular & first
    add(vc[i0], own[i0], 0.0, 0.0, (4.0 * big_r * (np.cos(th) - 1.0) * denom)[i0])
    # k = 1: 3 a + 3 b - 6 P.
    add(vc[single], e.edge[single], 0.0, 0.0, 3.0)
    add(vc[single], e.trail[single], 0.0, 0.0, 3.0)
    add(vc[single], own[single], 0.0, 0.0, -6.0)

    # --- corners: the vertex itself, tangents along the sector's two bounding edges
    e = ring.entries(corner)
    first = e.i == 0
    last = e.i == np.where(ring.open[e.row], e.n - 1, 0)
    add(e.row[first], vertices[e.row[first]], 1.0, -1.0, -1.0)
    add(e.row[first], e.edge[first], 0.0, 1.0, 0.0)
    add(e.row[last], e.trail[last], 0.0, 0.0, 1.0)

    # --- darts and valence 2: eigenvectors of the local subdivision matrix
    e = ring.entries(eigen)
    for key in sorted(set(zip(rule[eigen].tolist(), n_faces[eigen].tolist()))):
        r_, n_ = key
        members = np.flatnonzero(eigen & (rule == r_) & (n_faces == n_))
        sel = np.isin(e.row, members)
        position, t1, t2 = _eigen_masks(r_ == Rule.DART, n_)
        m_row, m_i = e.row[sel], e.i[sel]
        first = m_i == 0
        add(m_row[first], vertices[m_row[first]], position[0], t1[0], t2[0])
        add(m_row, e.edge[sel], position[1 + m_i], t1[1 + m_i], t2[1 + m_i])
        add(m_row, e.diag[sel], position[1 + n_ + m_i], t1[1 + n_ + m_i], t2[1 + n_ + m_i])

    # --- isolated vertices
    iso = np.flatnonzero(isolated)
    add(iso, vertices[iso], 1.0, 0.0, 0.0)

    r = np.concatenate(rows) if rows else np.zeros(0, np.int64)
    cc = np.concatenate(cols) if cols else np.zeros(0, np.int64)

    def build(w):
        m = sp.csr_array((np.concatenate(w).astype(np.float64) if w else np.zeros(0), (r, cc)), shape=(k, nv))
        m.sum_duplicates()
        m.eliminate_zeros()
        return m

    return build(wp), build(wt1), build(wt2)


class _Rings:
    """Each vertex's corners in counter-clockwise order (face `i` between edges `i` and `i + 1`), starting
    at the sector used for its masks: crease and corner vertices at the leading sharp edge of the sector that
    holds their first corner, darts at their sharp edge, other vertices at edge 0."""

    def __init__(self, mesh: Mesh, classes, vertices: np.ndarray):
        offsets = mesh.vertex_corner_offsets
        counts = np.diff(offsets)[vertices]
        row = np.repeat(np.arange(len(vertices)), counts)
        start = np.zeros(len(vertices) + 1, dtype=np.int64)
        np.cumsum(counts, out=start[1:])
        rank = np.arange(int(counts.sum())) - start[row]
        n = counts[row]
        v = vertices[row]
        boundary = mesh.is_boundary_vertex[v]
        # vertex_corners run clockwise (each corner's outgoing edge leads to the next face); reverse them.
        # Interior rings keep their first corner first; boundary rings start at the last corner, whose
        # outgoing edge is the leading boundary edge.
        source = np.where(boundary, n - 1 - rank, (n - rank) % np.maximum(n, 1))
        ccw = mesh.vertex_corners[offsets[v] + source]
        sharp = sharp_edges(mesh)[mesh.corner_edge[ccw]]  # edge i of the ccw ring is corner i's outgoing edge
        rule = classes.rule[v]
        n_sharp = np.bincount(row, weights=sharp, minlength=len(vertices)).astype(np.int64)
        split = (n_sharp >= 2)[row] & np.isin(rule, [Rule.CREASE, Rule.CORNER])
        dart = rule == Rule.DART
        # Leading edge: edge 0 if it is sharp, else the last sharp edge (cyclically before edge 0).
        last_sharp = scatter_max(len(vertices), row[sharp], rank[sharp], -1)
        lead = np.where(np.append(sharp, False)[start[:-1]], 0, last_sharp)
        shift = np.where(split | dart, lead[row], 0)
        order = (rank + shift) % np.maximum(n, 1)
        corner = np.empty_like(ccw)
        corner[start[row] + rank] = ccw[start[row] + order]
        sharp_rot = sharp[start[row] + order]
        # Sector length of split vertices: up to the next sharp edge after edge 0.
        later = sharp_rot & (rank > 0)
        next_sharp = scatter_min(len(vertices), row[later], rank[later], 10**9)
        size = np.where((n_sharp >= 2) & np.isin(classes.rule[vertices], [Rule.CREASE, Rule.CORNER]),
                        np.minimum(next_sharp, counts), counts)
        self.open = (n_sharp >= 2) & np.isin(classes.rule[vertices], [Rule.CREASE, Rule.CORNER])
        self.row, self.i, self.size = row, rank, size
        self.edge_nb = mesh.face_verts[mesh.corner_next[corner]]  # edge i
        self.diag_nb = mesh.face_verts[mesh.corner_next[mesh.corner_next[corner]]]  # face i
        self.trail_nb = mesh.face_verts[mesh.corner_prev[corner]]  # edge i + 1

    def entries(self, mask: np.ndarray):
        """The ring entries (faces of the sector) of the vertices in `mask`: `row, i, n, edge, diag, trail`."""
        keep = mask[self.row] & (self.i < self.size[self.row])
        return _Entries(self.row[keep], self.i[keep], self.size[self.row[keep]], self.edge_nb[keep],
                        self.diag_nb[keep], self.trail_nb[keep])


class _Entries:
    def __init__(self, row, i, n, edge, diag, trail):
        self.row, self.i, self.n, self.edge, self.diag, self.trail = row, i, n, edge, diag, trail


@functools.lru_cache(maxsize=None)
def _eigen_masks(dart: bool, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Masks `(position, t1, t2)` on the one-ring `(P, e_0..e_{n-1}, d_0..d_{n-1})` of a dart (sharp edge 0) or
    a smooth vertex of valence `n`, from the left eigenvectors of its local subdivision matrix."""
    mesh = _disk(n, dart)
    child, stencils = refine(mesh)
    ring = _Rings(mesh, classify_corners(mesh), np.array([0]))
    one_ring = np.concatenate([[0], ring.edge_nb, ring.diag_nb])
    cring = _Rings(child, classify_corners(child), np.array([0]))
    child_ring = np.concatenate([[0], cring.edge_nb, cring.diag_nb])
    a = stencils[child_ring].toarray()
    if not np.allclose(a[:, one_ring].sum(axis=1), 1.0):
        raise AssertionError("the one-ring is not closed under refinement")
    a = a[:, one_ring]
    values, left = np.linalg.eig(a.T)
    order = np.argsort(-np.abs(values))
    position = np.real(left[:, order[0]])
    position /= position.sum()
    if n == 2:  # triple subdominant eigenvalue 1/4: no tangent plane; corner tangents
        t1, t2 = np.zeros(len(a)), np.zeros(len(a))
        t1[[0, 1]] = [-1.0, 1.0]
        t2[[0, 2]] = [-1.0, 1.0]
        return position, t1, t2
    # Tangents: the left eigenvectors of the pair below 1, dual to the right ones (the characteristic map),
    # so that near the vertex x ~ l + t1 phi_1 + t2 phi_2; oriented counter-clockwise.
    left_pair, right_pair = invariant_pair(a, values[order[1]], values[order[2]])
    t = np.linalg.solve(left_pair @ right_pair.T, left_pair)
    phi = right_pair[:, 1 : n + 1]  # the characteristic map at the edge neighbours
    area = np.sum(phi[0] * np.roll(phi[1], -1) - np.roll(phi[0], -1) * phi[1])
    t1, t2 = t[0], t[1] if area > 0 else -t[1]
    scale = np.abs(np.concatenate([t1, t2])).max()
    return position, t1 / scale, t2 / scale


def _disk(n: int, dart: bool, radius: int = 3) -> Mesh:
    """Quads around vertex 0: `n` sectors of `radius x radius` quads (a disk); edge 0 infinitely sharp out to
    the rim for a dart."""
    r = radius
    ids = np.zeros((n, r + 1, r + 1), dtype=np.int64)
    count = 1
    for s in range(n):
        ids[s, 1:, :] = np.arange(count, count + r * (r + 1)).reshape(r, r + 1)
        count += r * (r + 1)
    for s in range(n):
        ids[s, 0, 1:] = ids[(s + 1) % n, 1:, 0]
    i, j = np.meshgrid(np.arange(r), np.arange(r), indexing="ij")
    faces = np.stack([ids[:, i, j], ids[:, i + 1, j], ids[:, i + 1, j + 1], ids[:, i, j + 1]], axis=-1)
    mesh = Mesh(faces.reshape(-1, 4), count)
    if not dart:
        return mesh
    ring = _Rings(mesh, classify_corners(mesh), np.array([0]))
    return mesh.with_tags(edge_sharpness={(0, int(ring.edge_nb[0])): 10.0})
