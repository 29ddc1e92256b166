"""Hypothesis strategies for generated cages: fans, strips, prisms with n-gon caps, single n-gons, and
quad-dominant grids (open, cylinders, tori) with triangles, hexagons, removed faces and hole tags; random crease,
corner and option tags on any of them.

Each strategy draws a `(mesh, positions)` pair of a valid manifold (meshes that `Mesh` rejects are never
returned: a removal that would make a vertex non-manifold is skipped). Positions are a smooth shape plus noise,
so faces are not planar and no two vertices coincide.
"""

import os

import numpy as np
from hypothesis import settings
from hypothesis import strategies as st

from ccjax import Mesh, TopologyError

settings.register_profile("default", deadline=None)
settings.register_profile("slow", deadline=None, max_examples=1000)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))


def examples(n: int) -> int:
    """`n` examples under the default profile, 10 n under `HYPOTHESIS_PROFILE=slow`."""
    return max(1, n * settings.default.max_examples // 100)


def _noisy(rng, positions, scale=0.05):
    return np.asarray(positions, np.float64) + rng.normal(scale=scale, size=np.shape(positions))


@st.composite
def fans(draw):
    """A fan of `n` triangles (or quads) around a centre vertex: a closed disk or an open fan."""
    n = draw(st.integers(3, 12))
    closed = draw(st.booleans())
    quads = draw(st.booleans())
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    angle = 2 * np.pi * np.arange(n) / n
    ring = np.stack([np.cos(angle), np.sin(angle), 0.2 * np.sin(3 * angle)], axis=1)
    if quads:  # centre, n ring vertices, n outer vertices between them: a fan of quads
        outer = 1.8 * np.stack([np.cos(angle + np.pi / n), np.sin(angle + np.pi / n), 0 * angle], axis=1)
        faces = [[0, 1 + k, 1 + n + k, 1 + (k + 1) % n] for k in range(n)]
        positions = np.concatenate([[[0, 0, 0.5]], ring, outer])
    else:
        faces = [[0, 1 + k, 1 + (k + 1) % n] for k in range(n)]
        positions = np.concatenate([[[0, 0, 0.5]], ring])
    if not closed:
        faces = faces[:-1]
    return Mesh(faces, len(positions)), _noisy(rng, positions)


@st.composite
def strips(draw):
    """A strip of `n` quads or `2 n` triangles, open or closed into a ring (a cylinder without caps)."""
    n = draw(st.integers(1, 10))
    closed = draw(st.booleans()) and n >= 3
    triangles = draw(st.booleans())
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    m = n if closed else n + 1
    ids = lambda k: (2 * (k % m), 2 * (k % m) + 1)  # noqa: E731
    faces = []
    for k in range(n):
        (a, b), (c, d) = ids(k), ids(k + 1)
        faces += [[a, c, b], [c, d, b]] if triangles else [[a, c, d, b]]
    t = np.arange(m) * (2 * np.pi / m if closed else 1.0)
    bottom = np.stack([np.cos(t), np.sin(t), 0 * t], 1) if closed else np.stack([t, 0 * t, 0 * t], 1)
    positions = np.stack([bottom, bottom + [0, 0, 1.0] if closed else bottom + [0, 1.0, 0]], 1).reshape(-1, 3)
    return Mesh(faces, len(positions)), _noisy(rng, positions)


@st.composite
def ngons(draw):
    """A single `n`-gon, or a prism whose two caps are `n`-gons (closed, or with one cap left open)."""
    n = draw(st.integers(3, 12))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    angle = 2 * np.pi * np.arange(n) / n
    ring = np.stack([np.cos(angle), np.sin(angle), 0 * angle], 1)
    kind = draw(st.sampled_from(["single", "prism", "open_prism"]))
    if kind == "single":
        return Mesh([list(range(n))], n), _noisy(rng, ring)
    faces = [[k, (k + 1) % n, n + (k + 1) % n, n + k] for k in range(n)]
    faces.append(list(range(n))[::-1])
    if kind == "prism":
        faces.append(list(range(n, 2 * n)))
    positions = np.concatenate([ring, ring + [0, 0, 1.0]])
    return Mesh(faces, 2 * n), _noisy(rng, positions)


@st.composite
def quad_dominant(draw):
    """A grid (open, cylinder or torus) of quads with some split into triangles, some pairs merged into
    hexagons, some removed (holes in the surface, where that keeps every vertex manifold), and some tagged as
    holes."""
    n, m = draw(st.integers(2, 6)), draw(st.integers(2, 6))
    wrap_u, wrap_v = draw(st.booleans()), draw(st.booleans())
    n, m = max(n, 3) if wrap_u else n, max(m, 3) if wrap_v else m
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    nu, nv = n + (not wrap_u), m + (not wrap_v)

    def vid(a, b):
        return (a % nu) * nv + (b % nv)

    kind = rng.choice(4, size=(n, m), p=[0.6, 0.15, 0.15, 0.1])  # quad, 2 triangles, merge with next in v, remove
    faces, removable, used = [], [], np.zeros((n, m), bool)
    for i in range(n):  # tiny generated meshes: loops here build test data only
        for j in range(m):
            if used[i, j]:
                continue
            used[i, j] = True
            quad = [vid(i, j), vid(i + 1, j), vid(i + 1, j + 1), vid(i, j + 1)]
            if kind[i, j] == 1:
                faces += [quad[:3], [quad[0], quad[2], quad[3]]]
            elif kind[i, j] == 2 and j + 1 < m and not used[i, j + 1]:
                used[i, j + 1] = True
                faces.append([quad[0], quad[1], quad[2], vid(i + 1, j + 2), vid(i, j + 2), quad[3]])
            else:
                removable.append(kind[i, j] == 3)
                faces.append(quad)
                continue
            removable += [False] * (len(faces) - len(removable))
    mesh = Mesh(faces, nu * nv)
    for k in np.flatnonzero(removable)[::-1]:  # remove marked quads where the rest stays a manifold
        rest = faces[:k] + faces[k + 1 :]
        try:
            mesh, faces = Mesh(rest, nu * nv), rest
        except TopologyError:
            pass
    theta, phi = np.meshgrid(np.arange(nu) / max(nu - 1, 1), np.arange(nv) / max(nv - 1, 1), indexing="ij")
    if wrap_u and wrap_v:
        theta, phi = 2 * np.pi * np.arange(nu)[:, None] / nu + 0 * phi, 2 * np.pi * np.arange(nv)[None] / nv + 0 * theta
        r = 2 + np.cos(phi)
        positions = np.stack([r * np.cos(theta), r * np.sin(theta), np.sin(phi)], -1)
    elif wrap_u:
        theta = 2 * np.pi * np.arange(nu)[:, None] / nu + 0 * phi
        positions = np.stack([np.cos(theta), np.sin(theta), 2 * phi], -1)
    elif wrap_v:
        phi = 2 * np.pi * np.arange(nv)[None] / nv + 0 * theta
        positions = np.stack([2 * theta, np.cos(phi), np.sin(phi)], -1)
    else:
        positions = np.stack([theta * n, phi * m, 0.3 * np.sin(3 * theta) * np.cos(2 * phi)], -1)
    positions = _noisy(rng, positions.reshape(-1, 3), 0.03)
    if draw(st.booleans()) and mesh.n_faces > 2:
        holes = rng.random(mesh.n_faces) < 0.2
        holes[int(rng.integers(0, mesh.n_faces))] = False  # some surface is left
        mesh = mesh.with_tags(holes=holes)
    return mesh, positions


@st.composite
def tagged(draw, meshes):
    """`meshes` with random crease and corner sharpness (semi-sharp and infinite) and random options."""
    mesh, positions = draw(meshes)
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    edges = rng.random(mesh.n_edges) < draw(st.sampled_from([0.0, 0.1, 0.3]))
    sharpness = np.where(edges, rng.choice([0.3, 1.0, 2.5, 10.0], size=mesh.n_edges), 0.0)
    corners = rng.random(mesh.n_vertices) < draw(st.sampled_from([0.0, 0.1]))
    corner_sharpness = np.where(corners, rng.choice([0.5, 3.0, 10.0], size=mesh.n_vertices), 0.0)
    options = dict(
        boundary=draw(st.sampled_from(["edge_only", "edge_and_corner", "none"])),
        crease_method=draw(st.sampled_from(["uniform", "chaikin"])),
        triangle_rule=draw(st.sampled_from(["catmark", "smooth"])),
    )
    return mesh.with_tags(edge_sharpness=sharpness, vertex_sharpness=corner_sharpness, **options), positions


def any_mesh():
    """Any of the generated families (untagged)."""
    return st.one_of(fans(), strips(), ngons(), quad_dominant())


def chart_seam_points(mesh: Mesh, params=(0.2, 0.35, 0.5, 0.65, 0.8)):
    """Points on the sides of the Ptex charts, paired where two charts share a side.

    A chart's corners are level-1 vertices (a quad chart: its 4 cage vertices; the chart of corner `j` of an
    `n`-gon: vertex `j`, the point of edge `j`, the face point, the point of edge `j - 1`). Each chart side is
    cut at level-1 vertices into segments (a quad's side at its edge point), and each segment sampled at
    `params` from its lower-numbered end, so equal keys `(lo, hi, p)` are the same surface point.

    **Returns:** `(chart, u, v, key)`: `(k,)` arrays, `key` an int label shared by the points that must agree.
    """
    face, corner = mesh.ptex_faces()
    n_v, n_f = mesh.n_vertices, mesh.n_faces
    start = mesh.face_offsets[face]
    size = mesh.face_sizes[face]
    quad = size == 4

    def vert(k):  # cage vertex of corner (corner + k) of each chart's face
        return mesh.face_verts[start + (corner + k) % size]

    def edge_point(a, b):
        return n_v + n_f + mesh.edge_index(np.stack([a, b], 1))

    v0, v1, v3 = vert(0), vert(1), vert(-1)
    c = np.where(quad[:, None], np.stack([v0, v1, vert(2), vert(3)], 1),
                 np.stack([v0, edge_point(v0, v1), n_v + face, edge_point(v3, v0)], 1))
    sides = [(0, 1, lambda t: (t, 0 * t)), (1, 2, lambda t: (1 + 0 * t, t)), (3, 2, lambda t: (t, 1 + 0 * t)),
             (0, 3, lambda t: (0 * t, t))]
    charts, us, vs, keys = [], [], [], []
    params = np.asarray(params)
    for a, b, uv in sides:
        ca, cb = c[:, a], c[:, b]
        mid = np.where(quad, edge_point(ca, cb), -1)
        for half in (0, 1):
            for p in params:
                t = np.where(quad, 0.5 * half + 0.5 * p, p)
                lo_end = np.where(quad, np.where(half == 0, ca, mid), ca)
                hi_end = np.where(quad, np.where(half == 0, mid, cb), cb)
                keep = quad | (half == 0)
                forward = lo_end < hi_end
                s = np.where(forward, p, 1 - p)
                key = np.stack([np.minimum(lo_end, hi_end), np.maximum(lo_end, hi_end), np.round(s * 1000)], 1)
                u, v = uv(t)
                charts.append(np.flatnonzero(keep))
                us.append(u[keep])
                vs.append(v[keep])
                keys.append(key[keep])
    key = np.concatenate(keys).astype(np.int64)
    _, label = np.unique(key, axis=0, return_inverse=True)
    return np.concatenate(charts), np.concatenate(us), np.concatenate(vs), label.reshape(-1)


def pole(n: int, *, seed: int = 0, noise: float = 0.01) -> tuple[Mesh, np.ndarray]:
    """OpenSubdiv's `catmark_pole<n>` for any valence `n`: `n` triangles around a pole vertex inside a ring of
    `n` quads (an open cap on the unit sphere, slightly perturbed); after one refinement the pole is an interior
    vertex of valence `n` among quads.

    **Returns:** `(mesh, positions (2 n + 1, 3))`: vertex 0 is the pole, `1..n` the inner ring, `n+1..2n` the outer.
    """
    k = np.arange(n)
    inner, outer = 1 + k, 1 + n + k
    nxt = (k + 1) % n
    triangles = np.stack([np.zeros(n, np.int64), inner, inner[nxt]], 1)
    quads = np.stack([inner, outer, outer[nxt], inner[nxt]], 1)
    angle = 2 * np.pi * k / n
    ring = lambda polar: np.stack([np.sin(polar) * np.cos(angle), np.sin(polar) * np.sin(angle),  # noqa: E731
                                   np.cos(polar) + 0 * angle], 1)
    positions = np.concatenate([[[0.0, 0.0, 1.0]], ring(0.3), ring(0.7)])
    positions += np.random.default_rng(seed).normal(scale=noise, size=positions.shape)
    return Mesh(triangles.tolist() + quads.tolist(), 2 * n + 1), positions
