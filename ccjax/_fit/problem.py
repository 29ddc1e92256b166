"""`FitProblem`: the data of one fit, fixed while it runs, in normalised coordinates.

Coordinates are normalised (centred on the targets' bounding box, divided by its diagonal) so float32 works at
any scale; every tolerance and weight of a fit is relative to that diagonal. The problem holds the host side
(the level-`k` refinement, the Ptex charts and the walk across them, the KD-tree samples of the surface, the
scipy matrices of the preconditioner) and, as `constants`, the device side that the jitted solves take as an
argument (`FitConstants`: the limit evaluator, the thin-plate operator, targets and start). All chart work of
the fit goes through its methods (`evaluate`, `closest_points`, `project`, `walk`, `nearest_samples`,
`vertex_scales`).

Foot points are `ccjax.project`'s (`_limit/project.py`: projected Newton with second derivatives on the exact
limit surface, chart walking, held at boundaries and creases), started at each target's nearest sample
(`closest_points`) or at given `(chart, uv)` (`project`); from a given start a foot point is never farther than
the start. `evaluate` is the same compiled program with no Newton step (`project_with_tangents(..., steps=0)`).
Every call is padded (with repeats of its rows) to one chunk size per fit and `steps` is traced, so a fit
compiles that program once, for any number of rows and steps.
"""

from typing import NamedTuple

import jax
import numpy as np
import scipy.sparse as sp
from jaxtyping import Array, Float, Int
from scipy.spatial import cKDTree

from .._errors import InputError
from .._inputs import check_integer, check_points, check_positions
from .._limit.evaluator import LimitEvaluator
from .._limit.patch_tables import patch_tables
from .._limit.project import project_with_tangents
from .._limit.stencils import limit_stencils
from .._operators.stencil import default_dtype
from .._ptex import PtexCharts
from .._refinement.hierarchy import compose, hierarchy
from .._topology.mesh import Mesh
from .jacobian import ChartProbes
from .cage_from_scan import boundary_loops
from .correspondence import SurfaceSamples
from .metrics import TriangleSearch
from .padded_rows import PaddedRows
from .regularizers import Regularization, thin_plate_factors
from .residuals import Coverage, FitConstants, robust_scale, robust_weights

__all__ = ["COVERAGE_LEVEL", "CoverageTerms", "Feet", "FitProblem", "NonFiniteError", "finite"]

COVERAGE_LEVEL = 1
"""The coverage term's sites are the centres of the level-1 quads (4 per quad face): against one per level-2 quad,
Nefertiti's fit at 1,000 faces (`fit_cage`, `Lifted(coverage=0.1)`) reached 0.0336% symmetric RMS against 0.0332%,
in rounds of 1.00 s against 1.24-1.43 s (0.99 s without the term): each solver step applies the sites' rows and
their transpose some 25 times, and the transpose is a scatter-add per row slot."""
_SCALE_FLOOR = 0.1  # least diagonal of a cage vertex, relative to the typical data diagonal
_MAX_CHUNK = 65536  # points per evaluation call outside the solves


class NonFiniteError(ArithmeticError):
    """NaN or Inf in the cage or on its surface during a fit (the fit reports `RESULTS.fit_nonfinite`)."""


def finite(array) -> Float[np.ndarray, "..."]:
    """`array` as float64 numpy; raises `NonFiniteError` if it holds NaN or Inf."""
    array = np.asarray(array, dtype=np.float64)
    if not np.isfinite(array).all():
        raise NonFiniteError("the solver produced NaN or Inf")
    return array


class Feet(NamedTuple):
    """Foot points of target points on the limit surface (host numpy): `chart (n,)`, `uv (n, 2)`, and the
    surface `position`, `du`, `dv` there (`(n, 3)` each)."""

    chart: Int[np.ndarray, " n"]
    uv: Float[np.ndarray, "n 2"]
    position: Float[np.ndarray, "n 3"]
    du: Float[np.ndarray, "n 3"]
    dv: Float[np.ndarray, "n 3"]


class CoverageTerms(NamedTuple):
    """The surface -> scan term at one cage: its device data, its energy and the sites' weights `(m,)`."""

    data: Coverage
    energy: float
    weights: Float[np.ndarray, " m"]


class FitProblem:
    """Everything fixed during a fit of `mesh`'s cage to target points, in normalised coordinates.

    A plain class, not an equinox Module: it holds host objects (KD-trees, scipy matrices, the chart atlas)
    and never enters `jit`; its device part `constants` (a `FitConstants` pytree) does.

    **Arguments:**

    - `mesh`: the cage's `Mesh` (topology fixed; any polygons, closed or open).
    - `cage`: `(n_vertices, 3)` starting cage.
    - `points`: `(n, 3)` target points.
    - `levels`: refinement level `k >= 1` of the surface whose samples seed the KD-tree search (the starts of
      `ccjax.project`) and whose thin-plate energy is the smoothness term.
    - `samples_per_side`: KD-tree samples per level-`k` quad side (`samples_per_side^2` per quad).
    - `evaluator`: a limit evaluator to use instead of `ccjax.LimitEvaluator(mesh)`.
    - `surface`: the scan's triangles, a `trimesh.Trimesh` or `(vertices (s, 3), faces (t, 3))` in the units of
      `points`, or `None`: the surface -> scan term then measures each site against its closest point on them
      (`coverage`) instead of its nearest target point.

    **Attributes:** `mesh`, `levels`, `dtype`, `centre (3,)` and `diagonal` (the normalisation),
    `targets (n, 3)` and `cage (V, 3)` (normalised, float64), `n_points`, `refined_mesh` (level `k`),
    `evaluator`, `constants` (`FitConstants`), `thin_plate` (scipy `(n_refined, V)`), `samples`,
    `coverage_sites` (`SurfaceSamples` at `COVERAGE_LEVEL`; with `surface`, an open cage's boundary sites
    follow).

    Raises `InputError` for bad shapes, NaN/Inf, empty or flat targets, `TypeError` for a non-`Mesh`,
    `ValueError` for bad `levels` or `samples_per_side`.
    """

    def __init__(
        self,
        mesh: Mesh,
        cage: Float[np.ndarray, "V 3"],
        points: Float[np.ndarray, "n 3"],
        *,
        levels: int = 2,
        samples_per_side: int = 2,
        evaluator: LimitEvaluator | None = None,
        surface=None,
    ):
        if not isinstance(mesh, Mesh):
            raise TypeError(f"mesh must be a ccjax.Mesh, got {type(mesh).__name__}")
        levels = check_integer(levels, "levels (the refined surface of the KD-tree)", 1, integral_floats=True)
        samples_per_side = check_integer(samples_per_side, "samples_per_side", 1, integral_floats=True)
        cage = check_positions(mesh, cage)
        if cage.shape[1] != 3:
            raise InputError(f"cage must have shape (n_vertices, 3), got {cage.shape}")
        targets = check_points(points, "points")
        lo, hi = targets.min(axis=0), targets.max(axis=0)
        self.centre = 0.5 * (lo + hi)
        self.diagonal = float(np.linalg.norm(hi - lo))
        if not self.diagonal > 0:
            raise InputError(
                f"points span no volume: all {len(targets)} points coincide at {np.round(lo, 6).tolist()}"
            )
        self.mesh = mesh
        self.levels = int(levels)
        self.dtype = default_dtype()
        self.targets = (targets - self.centre) / self.diagonal
        self.cage = (cage - self.centre) / self.diagonal
        self.n_points = len(targets)
        meshes, matrices = hierarchy(mesh, self.levels)
        self._charts = PtexCharts(mesh, refined=meshes[1:])
        self.refined_mesh = meshes[-1]
        subdivision = compose(matrices, mesh.n_vertices)
        self._target_tree = cKDTree(self.targets)
        self._surface = None if surface is None else _scan_triangles(surface, self.centre, self.diagonal)
        # The patch tables are shared by the evaluator and the coverage term's host stencils.
        self._tables = patch_tables(mesh) if evaluator is None else None
        self.evaluator = LimitEvaluator(mesh, dtype=self.dtype, tables=self._tables) if evaluator is None else evaluator
        holes = np.asarray(self.evaluator.chart_hole)  # hole faces have no surface: no samples there
        self.samples = SurfaceSamples(self._charts, self.levels, int(samples_per_side), holes)
        self.coverage_sites = SurfaceSamples(self._charts, COVERAGE_LEVEL, 1, holes)
        self._at_boundary = None  # the sites on faces that touch the cage's boundary (with the scan's triangles)
        if self._surface is not None:
            if mesh.is_boundary_edge.any():  # an open cage: sites on its boundary curve too
                self.coverage_sites = self.coverage_sites.joined(
                    SurfaceSamples.on_boundary(self._charts, COVERAGE_LEVEL + 1, holes))
            touches = np.bincount(mesh.corner_face, weights=mesh.is_boundary_vertex[mesh.face_verts],
                                  minlength=mesh.n_faces) > 0
            self._at_boundary = touches[self._charts.chart_face[self.coverage_sites.chart]]
        factors = thin_plate_factors(self.refined_mesh, matrices)
        self.thin_plate = compose(factors, mesh.n_vertices)
        thin_plate_op = PaddedRows.from_scipy(self.thin_plate, self.dtype)  # one gather per use when compiled
        self._thin_plate_diag = np.asarray(self.thin_plate.multiply(self.thin_plate).sum(axis=0)).ravel()
        self._subdivision_sq = sp.csr_array(subdivision.multiply(subdivision))
        self.constants = FitConstants(self.evaluator, thin_plate_op, self.device(self.targets), self.device(self.cage))
        self.probes = ChartProbes(mesh, self.dtype)
        self._chunk = min(_bucket(self.n_points), _MAX_CHUNK)
        self._coverage_stencils: tuple[tuple[sp.csr_array, ...], PaddedRows] | None = None

    # ---------------------------------------------------------------------------------------- conversions

    def device(self, array) -> Float[Array, "..."]:
        """`array` on the device in the fit's dtype."""
        return jax.device_put(np.asarray(array, self.dtype))  # converted on the host: jnp.asarray would compile

    def to_data(self, positions: Float[np.ndarray, "V 3"]) -> Float[np.ndarray, "V 3"]:
        """Normalised positions back in the units of the data."""
        return self.centre + self.diagonal * positions

    def term_weights(self, regularization: Regularization, iteration: int) -> tuple[float, float]:
        """`(smoothness, pull)` weights of outer iteration `iteration`: the relative weights of
        `regularization` scaled by `n_points / n_rows` of each term (`regularizers.py`)."""
        smooth = regularization.smoothness_at(iteration) * self.n_points / self.refined_mesh.n_vertices
        pull = regularization.pull * self.n_points / self.mesh.n_vertices
        return smooth, pull

    # ------------------------------------------------------------------------------------- the surface

    def evaluate(
        self, positions: Float[np.ndarray, "V 3"], chart: Int[np.ndarray, " m"], uv: Float[np.ndarray, "m 2"]
    ) -> tuple[Float[np.ndarray, "m 3"], Float[np.ndarray, "m 3"], Float[np.ndarray, "m 3"]]:
        """Numpy `(position, du, dv)` of the surface of `positions` at `(chart, uv)`.

        The program of `project` with no Newton step (`_feet`), so the fit compiles one surface program for
        everything. Raises `NonFiniteError` if the surface evaluates to NaN or Inf.
        """
        feet = self._feet(positions, np.zeros((len(chart), 3)), chart, uv, 0)
        return feet.position, feet.du, feet.dv

    def closest_points(self, positions: Float[np.ndarray, "V 3"], newton_steps: int) -> Feet:
        """Foot points of every target on the surface of `positions`: `ccjax.project` (at most `newton_steps`
        Newton steps, fewer where all points converged) from each target's nearest KD-tree sample
        (`nearest_samples`)."""
        _, chart, uv = self.nearest_samples(positions)
        return self._feet(positions, self.targets, chart, uv, newton_steps)

    def project(
        self,
        positions: Float[np.ndarray, "V 3"],
        chart: Int[np.ndarray, " m"],
        uv: Float[np.ndarray, "m 2"],
        steps: int,
        index: Int[np.ndarray, " m"] | None = None,
    ) -> Feet:
        """Foot points by `ccjax.project` (at most `steps` Newton steps) from `(chart, uv)`, for every target or
        for `targets[index]`; no foot point is farther from its target than its start."""
        targets = self.targets if index is None else self.targets[index]
        return self._feet(positions, targets, chart, uv, steps)

    def spare_rows(self, m: int) -> int:
        """How many more rows a `project` call of `m` rows could take at no cost (the padding of its last
        chunk)."""
        return (-m) % self._chunk

    def _feet(self, positions, targets, chart, uv, steps: int) -> Feet:
        """`ccjax.project` of `targets (m, 3)` from `(chart (m,), uv (m, 2))` on the surface of `positions`
        (`steps = 0`: the surface at the starts), in chunks of one size per fit (padded with repeats of the
        chunk's rows), so that every call of a fit, any `m` and any `steps`, runs one compiled program."""
        m = len(chart)
        chunk = self._chunk
        device_points = self.device(positions)
        chart = np.asarray(chart, np.int32)
        uv = np.clip(np.asarray(uv, np.float64), 0.0, 1.0)
        parts = []
        for begin in range(0, m, chunk):
            rows = np.resize(np.arange(begin, min(begin + chunk, m)), chunk)
            init = (jax.device_put(chart[rows]), self.device(uv[rows, 0]), self.device(uv[rows, 1]))
            found, du, dv = project_with_tangents(self.evaluator, device_points, self.device(targets[rows]), init=init,
                                                  steps=steps)
            out = (found.chart, np.stack([found.u, found.v], axis=1), found.foot_points, du, dv)
            parts.append([np.asarray(a)[: min(chunk, m - begin)] for a in out])
        if not parts:
            return Feet(np.zeros(0, np.int32), np.zeros((0, 2)), *(np.zeros((0, 3)) for _ in range(3)))
        feet = Feet(*(np.concatenate([part[k] for part in parts]).astype(np.int64 if k == 0 else np.float64)
                      for k in range(5)))
        if not all(np.isfinite(a).all() for a in feet[1:]):
            raise NonFiniteError("the limit surface evaluated to NaN or Inf")
        return feet

    def walk(self, chart: Int[np.ndarray, " m"], uv: Float[np.ndarray, "m 2"]) -> tuple[Int[np.ndarray, " m"], Float[np.ndarray, "m 2"]]:
        """Moves chart points whose `uv` left `[0, 1]^2` into the chart they walked into (`PtexCharts.walk`)."""
        return self._charts.walk(chart, uv)

    def nearest_samples(
        self, positions: Float[np.ndarray, "V 3"]
    ) -> tuple[Float[np.ndarray, " n"], Int[np.ndarray, " n"], Float[np.ndarray, "n 2"]]:
        """`(distance, chart, uv)` of each target's nearest KD-tree sample of the surface of `positions`."""
        sites = self.evaluate(positions, self.samples.chart, self.samples.uv)[0]
        distance, nearest = cKDTree(sites).query(self.targets, workers=-1)
        return distance, self.samples.chart[nearest], self.samples.uv[nearest]

    # ------------------------------------------------------------------------------------ the terms

    def coverage_stencils(self) -> tuple[tuple[sp.csr_array, ...], PaddedRows]:
        """The limit position and its first and second derivatives at the coverage sites as sparse rows over the
        cage (`(position, du, dv, duu, duv, dvv)`, `(m, V)` scipy CSR each, from the host twin of the evaluator,
        `limit_stencils`), and the positions' rows on the device (`PaddedRows`). Built on first use (0.05 s for
        3,700 sites) and kept."""
        if self._coverage_stencils is None:
            sites = self.coverage_sites
            tables = patch_tables(self.mesh) if self._tables is None else self._tables
            stencils = limit_stencils(tables, sites.chart, sites.uv[:, 0], sites.uv[:, 1], derivatives=2)
            self._coverage_stencils = (tuple(stencils), PaddedRows.from_scipy(stencils[0], self.dtype))
        return self._coverage_stencils

    def coverage(self, positions: Float[np.ndarray, "V 3"], weight: float) -> CoverageTerms:
        """The surface -> scan term of weight `weight` at `positions`: at each site (one per level-1 quad,
        `COVERAGE_LEVEL`, and with the scan's triangles along an open cage's boundary), an anchor point and a unit
        normal, the residual being `n . (S - anchor)`, and the site's weight (`weight x n / n_sites`,
        Cauchy-reweighted by the site's distance so that sites over holes in the scan drop out).

        With the scan's triangles (`surface`), the anchor is the site's closest point on them and the normal
        that triangle's: the point-to-plane residual of ICP. Moving the surface along itself changes it only to
        second order, so it pulls the surface onto the scan without making the cage slide. As in ICP, a site
        drops out when its closest point is on the scan's boundary (it lies over a hole) or on a triangle that
        faces away from the surface's normal there (cosine below `_FACING`, up to the scan's orientation: the
        far side of a thin part). An open cage also has sites on its boundary curve (`SurfaceSamples.on_boundary`,
        level 2), and on the faces that touch its boundary a site whose closest point is on the scan's boundary
        lies beyond the scan's edge: it is pulled to that point (point to point: the normal is the direction
        from it), at full weight. Nothing else holds an open surface where the points end (on a synthetic open
        height field 0.9% of the surface reached up to 1.1% of the diagonal past the scan's edge, 80% of the
        surface -> scan error; `benchmarks/RESULTS.md`, section Scans).

        Without them, the anchor is the site's nearest target point. The plane residual `n . (S - x)` of a site
        `S` and its nearest target `x` is biased: on a surface that passes through every target it is
        `-n . (x - S)`, the surface's height over its tangent plane at the target's tangential offset `t`, about
        `kappa t^2 / 2` (on Spot's surface with 1,500 sampled points, it raised the fit's symmetric RMS from
        0.038% to 0.068%). So the anchor is moved along the site's normal `n` to the surface's osculating
        paraboloid `S + a S_u + b S_v + (a^2 S_uu + 2 a b S_uv + b^2 S_vv) / 2` under the target (`(a, b)` the
        target's tangential coordinates), which leaves a residual of third order in `t`. The paraboloid's height
        is clamped between 0 and the target's height over the tangent plane, so that the corrected residual is
        never larger than the plain one (on a wrinkled start the curvature is far from the scan's). What remains
        is a force along the surface wherever the target lies off to one side (`Lifted`'s `coverage`)."""
        sites = self.coverage_sites
        (position_rows, *derivative_rows), device_rows = self.coverage_stencils()
        position = position_rows @ positions
        if not np.isfinite(position).all():
            raise NonFiniteError("the limit surface evaluated to NaN or Inf")
        pair = self._onto_triangles if self._surface is not None else self._toward_points
        anchor, normal, distance, dropped, beyond = pair(position, [rows @ positions for rows in derivative_rows])
        residual = np.sum(normal * (position - anchor), axis=1)
        plain = ~dropped & ~beyond
        scale = robust_scale(distance[plain] if plain.any() else distance, 2e-3)
        cauchy = np.where(beyond, 1.0, robust_weights(distance, "cauchy", scale))  # beyond the edge: full weight
        weights = weight * self.n_points / len(sites) * cauchy
        weights[dropped] = 0.0
        data = Coverage(device_rows, self.device(anchor), self.device(normal), self.device(np.sqrt(weights)))
        return CoverageTerms(data, 0.5 * float(np.sum(weights * residual**2)), weights)

    def _onto_triangles(self, position, derivatives):
        """`coverage`'s pairs on the scan's triangles: `(anchor, normal, distance, dropped, beyond)` of each site
        at `position (m, 3)`, `derivatives` the surface's `(du, dv, duu, duv, dvv)` there."""
        search, face_normals, rim = self._surface
        distance, triangle, barycentric = search.closest(position)
        corners = search.faces[triangle]
        anchor = np.einsum("mk,mkd->md", barycentric, search.vertices[corners])
        normal = face_normals[triangle]
        # As ICP rejects such pairs, a site gets no residual when its closest point is on the scan's boundary (the
        # site lies over a hole) or on a triangle that does not face the same way as the surface there (the far
        # side of a thin part; the scan's orientation may be either).
        surface_normal = np.cross(derivatives[0], derivatives[1])
        facing = np.sum(normal * surface_normal, axis=1) / np.maximum(np.linalg.norm(surface_normal, axis=1), 1e-30)
        facing = facing if np.median(facing) >= 0 else -facing
        on_rim = np.all(rim[corners] | (barycentric <= 1e-9), axis=1)
        # Near the cage's own boundary such a site is beyond the scan's edge instead: it is pulled back to that
        # point (point to point), whatever its distance.
        beyond = on_rim & self._at_boundary
        offset = position - anchor
        normal = np.where(beyond[:, None], offset / np.maximum(np.linalg.norm(offset, axis=1, keepdims=True), 1e-30),
                          normal)
        return anchor, normal, distance, ~beyond & (on_rim | (facing < _FACING)), beyond

    def _toward_points(self, position, derivatives):
        """`coverage`'s pairs with the nearest target points, the anchor on the osculating paraboloid (as
        `_onto_triangles`; no site is dropped or beyond)."""
        du, dv, duu, duv, dvv = derivatives
        if not all(np.isfinite(a).all() for a in derivatives):
            raise NonFiniteError("the limit surface evaluated to NaN or Inf")
        distance, nearest = self._target_tree.query(position, workers=-1)
        normal = np.cross(du, dv)
        normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-30)
        height = _paraboloid_height(self.targets[nearest] - position, normal, du, dv, duu, duv, dvv)
        none = np.zeros(len(position), dtype=bool)
        return self.targets[nearest] - height[:, None] * normal, normal, distance, none, none

    def vertex_scales(
        self,
        chart: Int[np.ndarray, " n"],
        uv: Float[np.ndarray, "n 2"],
        weights: Float[np.ndarray, " n"],
        smoothness: float,
        pull: float,
        coverage: CoverageTerms | None = None,
    ) -> Float[np.ndarray, " V"]:
        """`(V,)` Jacobi scales of the cage block: `diag(J^T J)^(-1/2)` (data term approximated on level k),
        the coverage sites counted as more data rows."""
        if coverage is not None:
            chart = np.concatenate([chart, self.coverage_sites.chart])
            uv = np.concatenate([uv, self.coverage_sites.uv])
            weights = np.concatenate([weights, coverage.weights])
        vertex = self._charts.nearest_vertex(chart, uv, self.levels)
        mass = np.bincount(vertex, weights=weights, minlength=self.refined_mesh.n_vertices)
        data = self._subdivision_sq.T @ mass
        diag = data + smoothness * self._thin_plate_diag + pull
        # Vertices with little data get at least a tenth of the typical data curvature: Marquardt's scaled
        # damping would otherwise leave them undamped, and the data-free parts of the surface could fly off.
        with_data = data[data > 0]
        typical = float(np.median(with_data)) if with_data.size else max(float(diag.max()), 1e-30)
        return 1.0 / np.sqrt(np.maximum(diag, _SCALE_FLOOR * typical))


_FACING = 0.5
"""The least cosine between the surface's normal at a coverage site and the normal of its closest scan triangle
for the site to be pulled onto it (`FitProblem.coverage`)."""


def _scan_triangles(surface, centre: Float[np.ndarray, " 3"], diagonal: float):
    """`(TriangleSearch, unit face normals (t, 3), rim (s,) bool)` of a scan's triangles (`FitProblem`'s
    `surface`: a trimesh or a `(vertices, faces)` pair), normalised like the targets; `rim` marks the vertices on
    the scan's boundary (edges of one triangle). A degenerate triangle's normal is 0 (its sites get no
    residual)."""
    if hasattr(surface, "vertices") and hasattr(surface, "faces"):
        vertices, faces = surface.vertices, surface.faces
    elif isinstance(surface, (tuple, list)) and len(surface) == 2:
        vertices, faces = surface
    else:
        raise InputError(f"surface must be a trimesh.Trimesh or a (vertices, faces) pair, got {type(surface).__name__}")
    vertices = check_points(vertices, "surface vertices")
    faces = np.asarray(faces)
    if faces.ndim != 2 or faces.shape[1] != 3 or not faces.size or not np.issubdtype(faces.dtype, np.integer):
        raise InputError(f"surface faces must be a non-empty (t, 3) integer array of triangles, got shape "
                         f"{faces.shape} of {faces.dtype}")
    bad = np.flatnonzero((faces < 0).any(axis=1) | (faces >= len(vertices)).any(axis=1))
    if bad.size:
        raise InputError(f"surface face {int(bad[0])} has a vertex index out of range 0..{len(vertices) - 1}: "
                         f"{faces[bad[0]].tolist()}")
    vertices = (vertices - centre) / diagonal
    faces = faces.astype(np.int64)
    corners = vertices[faces]
    normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.where(length > 0, normals / np.where(length > 0, length, 1.0), 0.0)
    rim = np.zeros(len(vertices), dtype=bool)
    rim[boundary_loops(faces, len(vertices))[0].ravel()] = True
    return TriangleSearch(vertices, faces), normals, rim


def _paraboloid_height(
    offset: Float[np.ndarray, "m 3"],
    normal: Float[np.ndarray, "m 3"],
    du: Float[np.ndarray, "m 3"],
    dv: Float[np.ndarray, "m 3"],
    duu: Float[np.ndarray, "m 3"],
    duv: Float[np.ndarray, "m 3"],
    dvv: Float[np.ndarray, "m 3"],
) -> Float[np.ndarray, " m"]:
    """`(m,)` heights over the tangent plane of the osculating paraboloid of the surface at `m` sites (tangents
    `du`, `dv`, second derivatives `duu`, `duv`, `dvv`, unit `normal`), under points at `offset` from them: with
    `(a, b)` the offset's tangential coordinates, `n . (a^2 S_uu + 2 a b S_uv + b^2 S_vv) / 2`, clamped between 0
    and the offset's own height `n . offset` (`FitProblem.coverage`)."""
    g11, g12, g22 = (np.sum(x * y, axis=1) for x, y in ((du, du), (du, dv), (dv, dv)))
    r1, r2 = np.sum(du * offset, axis=1), np.sum(dv * offset, axis=1)
    det = np.maximum(g11 * g22 - g12**2, 1e-30)
    a, b = (g22 * r1 - g12 * r2) / det, (g11 * r2 - g12 * r1) / det
    height = 0.5 * np.sum(normal * (a[:, None] ** 2 * duu + 2 * (a * b)[:, None] * duv + b[:, None] ** 2 * dvv), axis=1)
    above = np.sum(normal * offset, axis=1)
    return np.clip(height, np.minimum(above, 0.0), np.maximum(above, 0.0))


def _bucket(n: int) -> int:
    """The smallest of `2^k`, `1.5 x 2^k` (at least 1024) that holds `n`."""
    size = 1024
    while size < n:
        size = size * 3 // 2 if size & (size - 1) == 0 else size * 4 // 3
    return size
