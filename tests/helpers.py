"""Shared test scaffolding: named shapes, generated meshes, point-set matching, finite differences."""

import pathlib

import numpy as np
import pytest
from scipy.spatial import cKDTree

import ccjax

DATA = pathlib.Path(__file__).parent / "data"
FIXTURES = pathlib.Path(__file__).parent / "reference" / "fixtures"

CUBE = [[0, 1, 3, 2], [2, 3, 5, 4], [4, 5, 7, 6], [6, 7, 1, 0], [1, 7, 5, 3], [6, 0, 2, 4]]
"""The faces of a cube, counter-clockwise from outside."""


def raises_topology(code, faces, *args, match=None, **kwargs):
    """The `TopologyError` that `Mesh(faces, *args, **kwargs)` raises, checked to carry `code`."""
    with pytest.raises(ccjax.TopologyError, match=match) as info:
        ccjax.Mesh(faces, *args, **kwargs)
    assert info.value.code is code
    return info.value


def shape(name: str, **kwargs):
    """`(mesh, positions)` of a test shape by name: OpenSubdiv's `catmark_<name>` or a Crane cage."""
    crane = {"spot": "spot_control_mesh.obj", "blub": "blub_control_mesh.obj", "bob": "bob_controlmesh.obj"}
    path = DATA / crane.get(name, f"catmark_{name}.obj")
    return ccjax.load_obj(path, **kwargs)


def grid(n: int, m: int, *, wrap_u: bool = False, wrap_v: bool = False):
    """An `n x m` quad grid in the plane z = 0 (a cylinder or torus topology when wrapped).

    **Returns:** `(faces (n m', 4), positions)`, vertex `(i, j)` at index `i * (m + 1 - wrap_v) + j`.
    """
    nu, nv = n + (not wrap_u), m + (not wrap_v)
    i, j = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")

    def vid(a, b):
        return (a % nu) * nv + (b % nv)

    faces = np.stack([vid(i, j), vid(i + 1, j), vid(i + 1, j + 1), vid(i, j + 1)], axis=-1).reshape(-1, 4)
    gi, gj = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    positions = np.stack([gi, gj, np.zeros_like(gi)], axis=-1).reshape(-1, 3).astype(np.float64)
    return faces, positions


def holed_square(hole: float = 0.6):
    """An open 6 x 6 quad grid cage over `[0, 6]^2` (flat) and a bumpy scan over `[0.8, 5.2]^2` with a round hole
    of radius `hole` at `(3, 3)`: the cage's surface reaches 0.8 past the scan's edge all round.

    **Returns:** `(mesh, cage (49, 3), scan (trimesh), points (2000, 3) on the scan)`.
    """
    import trimesh

    faces, cage = grid(6, 6)
    g = np.linspace(0.8, 5.2, 45)
    x, y = (a.ravel() for a in np.meshgrid(g, g, indexing="ij"))
    vertices = np.stack([x, y, 0.3 * np.sin(x) * np.cos(y)], axis=1)
    index = np.arange(45 * 45).reshape(45, 45)
    quads = np.stack([index[:-1, :-1], index[1:, :-1], index[1:, 1:], index[:-1, 1:]], axis=-1).reshape(-1, 4)
    centres = vertices[quads].mean(axis=1)
    quads = quads[np.hypot(centres[:, 0] - 3, centres[:, 1] - 3) > hole]
    scan = trimesh.Trimesh(vertices, np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]]), process=False)
    return ccjax.Mesh(faces, len(cage)), cage, scan, ccjax.sample_surface(scan, 2000, seed=1)


def torus(n: int, m: int, major: float = 2.0, minor: float = 1.0):
    """An `n x m` quad torus: `(faces, positions)`."""
    faces, _ = grid(n, m, wrap_u=True, wrap_v=True)
    i, j = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")
    theta, phi = 2 * np.pi * i / n, 2 * np.pi * j / m
    ring = major + minor * np.cos(phi)
    positions = np.stack([ring * np.cos(theta), ring * np.sin(theta), minor * np.sin(phi)], axis=-1)
    return faces, positions.reshape(-1, 3)


def diagonal(points) -> float:
    points = np.asarray(points)
    return float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))


def point_set_distance(a, b) -> float:
    """Symmetric Hausdorff distance between two point sets (nearest neighbours both ways)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return max(cKDTree(b).query(a)[0].max(), cKDTree(a).query(b)[0].max())


def subset_distance(subset, superset) -> float:
    """Largest distance from a point of `subset` to its nearest point of `superset`."""
    return float(cKDTree(np.asarray(superset, np.float64)).query(np.asarray(subset, np.float64))[0].max())


def bspline_basis(t):
    """Uniform cubic B-spline basis `[1, t, t^2, t^3] B` with the seed's matrix `B`; `(len(t), 4)`."""
    B = np.array([[1, 4, 1, 0], [-3, 0, 3, 0], [3, -6, 3, 0], [-1, 3, -3, 1]]) / 6.0
    t = np.asarray(t, np.float64)
    return np.stack([np.ones_like(t), t, t**2, t**3], axis=-1) @ B


def perturbed(mesh, positions, diag: float, noise: float = 0.02, seed: int = 0):
    """A poor start: `positions` smoothed by 3 umbrella steps of 1/2, plus Gaussian noise of RMS `noise x diag`."""
    from ccjax._fit.regularizers import umbrella_laplacian

    laplacian = umbrella_laplacian(mesh)
    start = positions.copy()
    for _ in range(3):
        start = start - 0.5 * (laplacian @ start)
    rng = np.random.default_rng(seed)
    return start + noise * diag * rng.standard_normal(start.shape) / np.sqrt(3)


def outliers(points, fraction: float, seed: int):
    """`(points, replaced)`: `points` with a `fraction` of them (indices `replaced`) swapped for gross outliers,
    uniform in the bounding box grown by 20% and farther than 1% of the diagonal from every point."""
    rng = np.random.default_rng(seed)
    lo, hi = points.min(axis=0), points.max(axis=0)
    pad = 0.2 * (hi - lo)
    out = points.copy()
    index = rng.choice(len(points), int(round(fraction * len(points))), replace=False)
    tree, diag = cKDTree(points), diagonal(points)
    replaced = []
    while len(replaced) < len(index):
        candidates = rng.uniform(lo - pad, hi + pad, size=(4 * len(index), 3))
        replaced += list(candidates[tree.query(candidates)[0] > 0.01 * diag])
    out[index] = np.asarray(replaced[: len(index)])
    return out, index


class CompileCounter:
    """Counts XLA backend compiles while active (`with CompileCounter() as compiles: ...; compiles.count`)."""

    EVENT = "/jax/core/compile/backend_compile_duration"

    def __init__(self):
        self.count = 0

    def _listen(self, event, duration, **kwargs):
        if event == self.EVENT:
            self.count += 1

    def __enter__(self):
        import jax.monitoring

        jax.monitoring.register_event_duration_secs_listener(self._listen)
        return self

    def __exit__(self, *exc):
        import jax.monitoring

        jax.monitoring.unregister_event_duration_listener(self._listen)
        return False


def ridge(matrix, vector, damping: float, weights=None):
    """Dense reference: `argmin |A x - b|^2 + damping sum_j weights_j x_j^2` (weights default to 1)."""
    matrix, vector = np.asarray(matrix), np.asarray(vector)
    weights = np.ones(matrix.shape[1]) if weights is None else np.asarray(weights)
    augmented = np.vstack([matrix, np.diag(np.sqrt(damping * weights))])
    return np.linalg.lstsq(augmented, np.concatenate([vector, np.zeros(matrix.shape[1])]), rcond=None)[0]
