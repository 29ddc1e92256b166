"""Accuracy of a fit: symmetric distances between a cage's limit surface and a target scan.

The limit surface is tessellated finely (level-`L` vertices pushed to their exact limit positions with the
limit masks, `L` chosen so the tessellation has a few hundred thousand triangles, at least level 3). Its chord
error is below the accuracies measured on the benchmark scans (Demosthenes' fit at 1,000 faces: symmetric RMS
0.0810% at level 3, 0.0808% at level 4), but not far below them on a fit to 0.01% of the diagonal (the synthetic
hand of `benchmarks/make_unseen_scans.py`: 0.0132% at level 3, 0.0121% at levels 4 and 5): pass `levels=4` there.
Distances are point-to-triangle (trimesh), independent of the fitting code:

- target -> surface: every target point to the tessellated limit surface;
- surface -> target: area-uniform samples of the limit surface to the target's triangles when the target is a
  mesh, else to the nearest target point (biased upward by the point spacing).

A scan with holes (the bunny's base) has no data there: given the patches that close its holes (`hole_fill`),
the samples of the surface nearer to a patch than to the scan lie *over holes*; they are left out of the
surface -> target figures and reported on their own (their share of the area, and their distance to the scan).
"""

import dataclasses

import numpy as np
from jaxtyping import Float
from scipy.spatial import cKDTree

from .._errors import InputError
from .._inputs import check_points, check_positions
from .._limit.masks import limit_masks
from .._refinement.hierarchy import subdivide
from .._topology.mesh import Mesh

__all__ = ["SurfaceDistance", "TriangleSearch", "closest_points", "limit_surface_mesh", "mesh_distance",
           "over_holes", "point_mesh_distance", "surface_distance"]


@dataclasses.dataclass(frozen=True)
class SurfaceDistance:
    """Distances between a limit surface and a target (data units; `relative()` divides by `diagonal`).

    **Attributes:** `to_surface_rms`, `to_surface_max` (target points -> surface), `to_target_rms`,
    `to_target_max` (surface samples -> target, leaving out the surface over holes), `diagonal` (the target's
    bounding-box diagonal), `over_holes_area` (the fraction of the surface's area that lies over holes of the
    target), `over_holes_rms`, `over_holes_max` (the distance of that part to the target; 0 when there is
    none); the properties `rms`, `max` are symmetric (RMS over both directions pooled with equal weight; max
    of both).
    """

    to_surface_rms: float
    to_surface_max: float
    to_target_rms: float
    to_target_max: float
    diagonal: float
    over_holes_area: float = 0.0
    over_holes_rms: float = 0.0
    over_holes_max: float = 0.0

    @property
    def rms(self) -> float:
        return float(np.sqrt(0.5 * (self.to_surface_rms**2 + self.to_target_rms**2)))

    @property
    def max(self) -> float:
        return float(max(self.to_surface_max, self.to_target_max))

    def relative(self) -> dict:
        """All figures divided by the target's bounding-box diagonal."""
        names = ("to_surface_rms", "to_surface_max", "to_target_rms", "to_target_max", "rms", "max",
                 "over_holes_rms", "over_holes_max")
        return {name: getattr(self, name) / self.diagonal for name in names}

    def __str__(self) -> str:
        r = self.relative()
        text = (
            f"symmetric RMS {100 * r['rms']:.4f}% / max {100 * r['max']:.3f}% of diagonal "
            f"(scan->surface RMS {100 * r['to_surface_rms']:.4f}% max {100 * r['to_surface_max']:.3f}%, "
            f"surface->scan RMS {100 * r['to_target_rms']:.4f}% max {100 * r['to_target_max']:.3f}%)"
        )
        if self.over_holes_area > 0:
            text += (f"; {100 * self.over_holes_area:.2f}% of the surface lies over holes of the scan "
                     f"(to the scan: RMS {100 * r['over_holes_rms']:.3f}% max {100 * r['over_holes_max']:.3f}%)")
        return text


def limit_surface_mesh(mesh: Mesh, positions: Float[np.ndarray, "n_vertices 3"], levels: int | None = None):
    """A `trimesh.Trimesh` of the level-`levels` refinement with exact limit positions (triangulated quads).

    **Arguments:**

    - `mesh`, `positions`: the cage, `(n_vertices, 3)`.
    - `levels`: the refinement level; default the finest with at most about 400,000 triangles (3 to 6).

    **Returns:** a `trimesh.Trimesh` (`2 x 4^levels x n_corners` triangles, holes left out).
    """
    positions = check_positions(mesh, positions)
    if levels is None:
        quads_per_level = mesh.n_corners
        levels = 1
        while levels < 6 and 2 * quads_per_level * 4 ** levels <= 400_000:
            levels += 1
        levels = max(levels, 3)
    refined_mesh, refined = subdivide(mesh, positions, levels)
    limit = limit_masks(refined_mesh)[0] @ refined
    import trimesh

    return trimesh.Trimesh(vertices=limit, faces=refined_mesh.without_holes().triangles(), process=False)


def point_mesh_distance(
    surface, points: Float[np.ndarray, "n 3"], *, k: int = 6, chunk: int = 20000
) -> Float[np.ndarray, " n"]:
    """`(n,)` distance from each point to a triangle mesh: exact point-triangle distances (`closest_points`).

    **Arguments:** `surface` (a `trimesh.Trimesh`), `points (n, 3)`, `k` (nearest vertices searched without
    gpytoolbox), `chunk` (points per batch).
    """
    search = TriangleSearch(surface.vertices, surface.faces, k=k, chunk=chunk,
                            rings=lambda: np.asarray(surface.vertex_faces))
    return search.nearest_triangles(points)[0]


def closest_points(
    vertices: Float[np.ndarray, "v 3"], faces, points: Float[np.ndarray, "n 3"], *, k: int = 6, chunk: int = 20000
) -> tuple[Float[np.ndarray, " n"], np.ndarray, Float[np.ndarray, "n 3"]]:
    """The closest point of a triangle mesh to each point: `(distance (n,), triangle (n,), barycentric (n, 3))`,
    the closest point being `barycentric @ vertices[faces[triangle]]` (`TriangleSearch.closest`, for one query).

    **Arguments:** `vertices (v, 3)`, `faces (f, 3)` int, `points (n, 3)`, `k`, `chunk` (points per batch).
    """
    return TriangleSearch(vertices, faces, k=k, chunk=chunk).closest(points)


class TriangleSearch:
    """Closest points on a fixed triangle mesh, for many queries: its search structure is built on the first
    query and kept.

    Exact point-triangle distances, through gpytoolbox's AABB tree when it is installed (the `points` extra,
    about 15x faster; built once, 0.08 s for 70k triangles, then 0.02 s for 3,700 points), else to the
    triangles around the `k` nearest vertices (a KD-tree of the vertices; memory bounded, unlike a bounding-box
    candidate search, however far the points are). A degenerate closest triangle (zero area) gets the
    barycentric coordinates of its nearest corner.

    **Arguments:** `vertices (v, 3)`, `faces (f, 3)` int, `k`, `chunk` (points per batch), `rings` (a function
    giving the `(v, degree)` faces around each vertex, -1 padded, such as a trimesh's cached `vertex_faces`;
    computed when needed otherwise).
    """

    def __init__(self, vertices: Float[np.ndarray, "v 3"], faces, *, k: int = 6, chunk: int = 20000, rings=None):
        self.vertices = np.asarray(vertices, dtype=np.float64)
        self.faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        self.k, self.chunk = int(k), int(chunk)
        self._rings = rings
        self._aabb = self._tree = self._ring = None
        self._gpytoolbox = None

    def nearest_triangles(self, points: Float[np.ndarray, "n 3"]) -> tuple[Float[np.ndarray, " n"], np.ndarray]:
        """`(distance (n,), triangle (n,))`: the distance to the mesh and the triangle where it is reached."""
        points = np.asarray(points, dtype=np.float64)
        found = self._through_aabb(points)
        return found if found is not None else self._through_rings(points)

    def closest(
        self, points: Float[np.ndarray, "n 3"]
    ) -> tuple[Float[np.ndarray, " n"], np.ndarray, Float[np.ndarray, "n 3"]]:
        """`(distance (n,), triangle (n,), barycentric (n, 3))`, the closest point being
        `barycentric @ vertices[faces[triangle]]`."""
        import trimesh

        points = np.asarray(points, dtype=np.float64)
        distance, triangle = self.nearest_triangles(points)
        corners = self.vertices[self.faces[triangle]]  # (n, 3, 3)
        with np.errstate(invalid="ignore", divide="ignore"):
            near = trimesh.triangles.closest_point(corners, points)
            barycentric = np.asarray(trimesh.triangles.points_to_barycentric(corners, near), dtype=np.float64)
        bad = ~np.isfinite(barycentric).all(axis=1)
        if bad.any():  # a degenerate triangle: its nearest corner
            nearest_corner = np.linalg.norm(corners[bad] - points[bad, None], axis=2).argmin(axis=1)
            barycentric[bad] = np.eye(3)[nearest_corner]
        return distance, triangle, barycentric

    def _through_aabb(self, points):
        """gpytoolbox's exact distances through its AABB tree in C++, or `None` (not installed, no faces, or a
        non-finite answer)."""
        if self._gpytoolbox is None:
            try:
                import gpytoolbox
            except ImportError:
                gpytoolbox = False
            self._gpytoolbox = gpytoolbox
        if self._gpytoolbox is False or not len(self.faces):
            return None
        faces = self.faces.astype(np.int32)
        # (its barycentric coordinates divide by zero on degenerate triangles: `closest` computes its own)
        with np.errstate(invalid="ignore", divide="ignore"):
            if self._aabb is None:
                self._aabb = self._gpytoolbox.squared_distance_precompute(self.vertices, faces)
            squared, index, _ = self._gpytoolbox.squared_distance(points, self.vertices, faces, use_cpp=True,
                                                                  cpp_aabb=self._aabb)
        squared = np.asarray(squared, dtype=np.float64).reshape(-1)
        if not np.isfinite(squared).all():
            return None
        return np.sqrt(np.maximum(squared, 0.0)), np.asarray(index, np.int64).reshape(-1)

    def _through_rings(self, points):
        """Exact distances to the triangles around each point's `k` nearest vertices."""
        import trimesh

        if self._tree is None:
            if self._rings is not None:
                self._ring = np.asarray(self._rings())
            else:
                self._ring = np.asarray(trimesh.Trimesh(self.vertices, self.faces, process=False).vertex_faces)
            self._tree = cKDTree(self.vertices)
        vertices, faces, ring, chunk = self.vertices, self.faces, self._ring, self.chunk
        k = min(self.k, len(vertices))
        distance, triangle = np.empty(len(points)), np.empty(len(points), dtype=np.int64)
        for begin in range(0, len(points), chunk):
            block = points[begin : begin + chunk]
            _, nearest = self._tree.query(block, k=k, workers=-1)
            candidates = ring[nearest.reshape(len(block), -1)].reshape(len(block), -1)  # (b, k * degree)
            valid = candidates >= 0
            safe = np.where(valid, candidates, 0)
            query = np.repeat(block, safe.shape[1], axis=0)
            near = trimesh.triangles.closest_point(vertices[faces[safe.ravel()]], query)
            d = np.where(valid, np.linalg.norm(near - query, axis=1).reshape(safe.shape), np.inf)
            best = d.argmin(axis=1)
            distance[begin : begin + chunk] = d[np.arange(len(block)), best]
            triangle[begin : begin + chunk] = safe[np.arange(len(block)), best]
        return distance, triangle


def over_holes(hole_fill, points: Float[np.ndarray, "n 3"], to_target: Float[np.ndarray, " n"]) -> np.ndarray:
    """`(n,)` bool: the `points` of a surface nearer to `hole_fill` (the patches that closed the target's holes; `None`
    or empty for none) than their distance `to_target` to the target, i.e. the surface over the target's holes."""
    if hole_fill is None or not len(getattr(hole_fill, "faces", [])):
        return np.zeros(len(points), dtype=bool)
    return point_mesh_distance(hole_fill, points) < to_target


def surface_distance(
    mesh: Mesh, positions: Float[np.ndarray, "n_vertices 3"], target_points: Float[np.ndarray, "n 3"],
    target_surface=None, *, hole_fill=None, levels: int | None = None, n_samples: int = 50_000, seed: int = 0,
) -> SurfaceDistance:
    """Symmetric distance between the limit surface of `(mesh, positions)` and a target.

    **Arguments:**

    - `mesh`, `positions`: the cage, `(n_vertices, 3)`.
    - `target_points`: `(n, 3)` the target's points.
    - `target_surface`: optionally the target as a `trimesh.Trimesh` (used for the surface -> target
      direction; else the nearest target point, biased upward by the point spacing).
    - `hole_fill`: optionally a `trimesh.Trimesh` of the patches that close the target's holes: the surface
      nearer to them than to the target is reported apart (module docs).
    - `levels`: the tessellation level of the limit surface (`limit_surface_mesh`).
    - `n_samples`, `seed`: area-uniform samples of the limit surface for the surface -> target direction.

    **Returns:** a `SurfaceDistance`.
    """
    surface = limit_surface_mesh(mesh, positions, levels)
    return mesh_distance(surface, target_points, target_surface, hole_fill=hole_fill, n_samples=n_samples,
                         seed=seed)


def mesh_distance(
    surface, target_points: Float[np.ndarray, "n 3"], target_surface=None, *, hole_fill=None,
    n_samples: int = 50_000, seed: int = 0,
) -> SurfaceDistance:
    """`surface_distance` for any triangle mesh `surface` (a `trimesh.Trimesh`: a tessellated limit surface, or
    a decimated scan measured the same way)."""
    import trimesh

    targets = check_points(target_points)
    if not np.ptp(targets, axis=0).any():
        raise InputError(f"surface_distance: the {len(targets)} target points coincide (no diagonal to relate to)")
    to_surface = point_mesh_distance(surface, targets)
    samples, _ = trimesh.sample.sample_surface(surface, int(n_samples), seed=seed)
    if target_surface is not None and len(getattr(target_surface, "faces", [])):
        to_target = point_mesh_distance(target_surface, samples)
    else:
        to_target, _ = cKDTree(targets).query(samples, workers=-1)
    over = over_holes(hole_fill, samples, to_target)
    area = float(over.mean())  # the samples are area-uniform: their share is the share of the area
    kept = to_target[~over] if (~over).any() else np.zeros(1)
    holes = to_target[over] if over.any() else np.zeros(1)
    diagonal = float(np.linalg.norm(targets.max(axis=0) - targets.min(axis=0)))
    return SurfaceDistance(
        float(np.sqrt(np.mean(to_surface**2))),
        float(to_surface.max()),
        float(np.sqrt(np.mean(kept**2))),
        float(kept.max()),
        diagonal,
        area,
        float(np.sqrt(np.mean(holes**2))),
        float(holes.max()),
    )
