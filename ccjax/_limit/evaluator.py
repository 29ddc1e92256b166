"""`LimitEvaluator`: exact evaluation of the Catmull-Clark limit surface at any `(chart, u, v)`.

Design (all topology on the host, once; evaluation is batched gathers on device):

1. Charts are refined adaptively, each chart uniformly: a quad chart stays at level 0 if its face is
   already an exact patch, else it is split into its `2^l x 2^l` level-`l` quads; a non-quad face's
   charts start at level 1. A quad is an exact patch when its one-ring is all quads and either every
   corner is regular (bicubic B-spline patch, with phantom points `2 P0 - P1` beyond smooth boundaries) or
   exactly one corner is extraordinary (Stam's case, see `_stam`). Level 1 suffices for all-quad meshes,
   level 2 for meshes with other faces; the 40k-quad torus stays at level 0.
2. One `StencilOperator` maps the base control points to the table `T0`: the level-`l` vertices that
   patches use, followed by the 16 control points of every boundary B-spline patch.
3. Every patch becomes one or more 17-row grids (16 B-spline control points and a base point, see
   `_patch_kernel.patch_sum`), stored in the orientation of the patch's cell: one per regular patch (a
   gather from `T0`), `3 n_max + 1` per extraordinary patch (one dense product per configuration). This
   `control_table` is the per-call precomputation, independent of the number of points.
4. A point `(chart, u, v)` finds its cell in the chart (one lookup), rotates `(u, v)` into the patch frame
   (extraordinary corner at the origin) to pick the sub-patch from `n = floor(-log2 max(s, t)) + 1`, and
   evaluates the bicubic B-spline of that grid and its derivatives in `(u, v)` directly (`patch_sum`: 17
   fused gathers per output channel, a single wide scatter-add in reverse mode).
"""

import dataclasses
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp

from .._errors import InputError, list_some
from .._operators.stencil import StencilOperator
from .._operators.vectors import safe_normalize
from .._refinement.hierarchy import compose
from .._refinement.refine import effective_holes, refine
from .._topology.mesh import Mesh
from .masks import reject_sharp_tags
from .._ptex import Frames, PtexCharts
from .patches import (
    EXTRAORDINARY,
    INVALID,
    ROTATIONS,
    Walker,
    INVERSE_ROTATIONS,
    corner_rank,
    ev_slots,
    grid_permutations,
    phantom_matrix,
    regular_grid,
    vertex_kinds,
)
from .patch_kernel import bspline_weights, patch_sum
from .stam import ev_table

__all__ = ["LimitEvaluator", "LimitFirstDerivatives", "LimitSecondDerivatives", "bspline_weights", "patch_sum"]

MAX_LEVEL = 4


class LimitFirstDerivatives(NamedTuple):
    """Positions and first partial derivatives, each `(n, d)`."""

    position: jax.Array
    du: jax.Array
    dv: jax.Array


class LimitSecondDerivatives(NamedTuple):
    """Positions, first and second partial derivatives, each `(n, d)`."""

    position: jax.Array
    du: jax.Array
    dv: jax.Array
    duu: jax.Array
    duv: jax.Array
    dvv: jax.Array


# --------------------------------------------------------------------------------------- host: patches


@dataclasses.dataclass
class _Patches:
    """Accepted patches of one level (host arrays)."""

    level: int
    face: np.ndarray  # (p,) faces of the level-l mesh
    chart: np.ndarray  # (p,)
    cell: np.ndarray  # (p,) cell index within the chart
    rot: np.ndarray  # (p,) rotation of the patch frame in its cell
    kind: np.ndarray  # (p,) 0 interior regular, 1 boundary regular, 2 extraordinary
    grid: np.ndarray  # (p, 16) level-l vertex ids of regular patches (-1 for phantom slots)
    sides: np.ndarray  # (p, 4) bool
    ev_key: list  # (p,) signature tuples for extraordinary patches, None otherwise
    ev_config: dict  # signature -> (indices into this level's patches, (p_g, W) vertex ids)


def _classify(mesh: Mesh, frames: Frames, faces: np.ndarray) -> tuple[np.ndarray, dict]:
    """Which of `faces` (of `mesh`) are exact patches, and their data. Returns `(valid, info)`."""
    walker = Walker(mesh)
    kind, ring_quads = vertex_kinds(mesh)
    p = len(faces)
    quad = mesh.face_sizes[faces] == 4
    corner0 = mesh.face_offsets[faces]
    corners = corner0[:, None] + np.arange(4)[None]
    corners = np.where(quad[:, None], corners, corner0[:, None])
    fv = mesh.face_verts[corners]
    k = kind[fv]
    n_ev = (k == EXTRAORDINARY).sum(axis=1)
    good = quad & ring_quads[fv].all(axis=1) & ~(k == INVALID).any(axis=1)
    regular = good & (n_ev == 0)
    single = good & (n_ev == 1)

    grid = np.full((p, 16), -1, dtype=np.int64)
    sides = np.ones((p, 4), dtype=bool)
    valid = np.zeros(p, dtype=bool)
    r_idx = np.flatnonzero(regular)
    g, s, ok = regular_grid(walker, corner0[r_idx])
    grid[r_idx], sides[r_idx] = g, s
    valid[r_idx] = ok

    q = np.argmax(k == EXTRAORDINARY, axis=1)
    rot = (frames.rot[faces] + np.where(single, q, 0)) % 4
    ev_key = [None] * p
    ev_config = {}
    e_idx = np.flatnonzero(single)
    frame = corner0[e_idx] + q[e_idx]
    v = mesh.face_verts[frame]
    boundary = mesh.is_boundary_vertex[v]
    n_faces = mesh.vertex_n_faces[v]
    rank = corner_rank(mesh, frame)
    position = np.where(boundary, rank, 0)
    keys = np.stack([boundary.astype(np.int64), n_faces, position], axis=1)
    for key in np.unique(keys, axis=0) if len(keys) else []:
        members = np.flatnonzero((keys == key).all(axis=1))
        b, nf, pos = bool(key[0]), int(key[1]), int(key[2])
        table = ev_table(b, nf, pos, mesh.boundary)
        start = np.zeros(len(members), np.int64) if b else rank[members]
        slots = ev_slots(walker, frame[members], start, nf)
        ok = table.check(slots)
        idx = e_idx[members]
        valid[idx] = ok
        signature = (b, nf, pos, mesh.boundary)
        for i in idx[ok]:
            ev_key[i] = signature
        ev_config[signature] = (idx[ok], slots[ok][:, table.selection])
    info = dict(grid=grid, sides=sides, rot=rot, ev_key=ev_key, ev_config=ev_config)
    return valid, info



def _build_patches(mesh: Mesh, max_level: int = MAX_LEVEL):
    """Refines charts until each is tiled by exact patches. Returns `(levels, patches, matrices)`."""
    n_charts = mesh.n_ptex_faces
    chart_level = np.full(n_charts, -1, dtype=np.int64)
    meshes, matrices, accepted = [mesh], [], []
    charts = PtexCharts(mesh)
    frames = charts.frames(0)
    level = 0
    while True:
        current = meshes[-1]
        in_chart = frames.chart >= 0
        pending_face = in_chart & (chart_level[np.maximum(frames.chart, 0)] < 0)
        faces = np.flatnonzero(pending_face)
        valid, info = _classify(current, frames, faces)
        bad_charts = np.unique(frames.chart[faces[~valid]])
        pending_charts = np.unique(frames.chart[faces])
        good_charts = np.setdiff1d(pending_charts, bad_charts)
        chart_level[good_charts] = level
        take = np.isin(frames.chart[faces], good_charts)
        if take.any():
            sel = np.flatnonzero(take)
            ev_config = {}
            remap = np.full(len(faces), -1, dtype=np.int64)
            remap[sel] = np.arange(len(sel))
            for key, (idx, config) in info["ev_config"].items():
                keep = take[idx]
                if keep.any():
                    ev_config[key] = (remap[idx[keep]], config[keep])
            kinds = np.where(
                np.array([k is not None for k in info["ev_key"]], dtype=bool)[sel],
                2,
                np.where(info["sides"][sel].all(axis=1), 0, 1),
            )
            cell_ij = frames.cells()[faces[sel]]
            depth = frames.depth[faces[sel]]
            accepted.append(
                _Patches(
                    level,
                    faces[sel],
                    frames.chart[faces[sel]],
                    cell_ij[:, 0] * (2**depth) + cell_ij[:, 1],
                    info["rot"][sel],
                    kinds,
                    info["grid"][sel],
                    info["sides"][sel],
                    [info["ev_key"][i] for i in sel],
                    ev_config,
                )
            )
        if (chart_level >= 0).all():
            return meshes, accepted, matrices, chart_level
        if level == max_level:
            left = np.flatnonzero(chart_level < 0)
            face, _ = mesh.ptex_faces()
            raise NotImplementedError(
                f"LimitEvaluator: {left.size} chart(s) are not tiled by exact patches after {max_level} "
                f"levels of refinement (charts {list_some(left)}, base faces {list_some(np.unique(face[left]))}); "
                "their neighbourhood has a feature without an exact evaluation rule (e.g. an interior "
                "vertex with two faces)"
            )
        child, matrix = refine(current)
        meshes.append(child)
        matrices.append(matrix)
        level += 1
        frames = charts.frames(level)


# ------------------------------------------------------------------------------------- device: B-spline


@eqx.filter_jit
def _evaluate_jit(evaluator: "LimitEvaluator", points, face, u, v, order: int):
    """Compiled once per input shape, so eager calls do not dispatch hundreds of small ops."""
    return evaluator._evaluate(evaluator.control_table(points), face, u, v, order)


_PERMS = grid_permutations()


def _clamp01(x: jax.Array) -> jax.Array:
    """Clamps to [0, 1] with derivative 1 at the ends (`jnp.clip` halves it there)."""
    return jnp.where(x < 0.0, 0.0, jnp.where(x > 1.0, 1.0, x))


# ----------------------------------------------------------------------------------------- evaluator


class LimitEvaluator(eqx.Module):
    """Exact evaluation of the limit surface of a Catmull-Clark cage at any `(chart, u, v)`.

    Build once on the host: `ev = ccjax.LimitEvaluator(mesh)`. Then, with control points
    `points (n_vertices, d)` of the base mesh and equal-length arrays `face` (int Ptex chart indices),
    `u`, `v` (in `[0, 1]`):

    - `ev(points, face, u, v)` -> positions `(n, d)`;
    - `ev.evaluate(points, face, u, v, derivatives=1)` -> `LimitFirstDerivatives(position, du, dv)`;
      `derivatives=2` -> `LimitSecondDerivatives(position, du, dv, duu, duv, dvv)`; `derivatives=0` ->
      positions;
    - `ev.normals(points, face, u, v)` -> unit normals `(n, 3)` (`du x dv`, normalised).

    Charts follow OpenSubdiv's Ptex convention (`Far::PtexIndices`, `mesh.ptex_faces()`): one chart per
    quad, `u` along corner 0 -> 1 and `v` along corner 0 -> 3; one chart per corner `j` of any other face,
    the child quad `(corner j, midpoint of edge j, centre, midpoint of edge j - 1)` of the first
    refinement, `u` from corner `j` toward the midpoint of edge `j`, `v` toward the midpoint of edge `j - 1`
    (as `Bfr::Parameterization`'s normalised sub-face coordinates). On an all-quad mesh chart = face.

    Everything is an equinox Module whose tables are pytree leaves: it works under `jit`, `vmap`, `grad`,
    `jvp`, `jacfwd`; outputs are linear in `points` and piecewise polynomial in `(u, v)`, differentiable in
    both (no NaN at `u = v = 0` or on seams; cell and level selection carry no gradient).

    Accuracy: regular patches are the bicubic B-spline (exact); extraordinary patches use tabulated
    powers of the local subdivision matrix (`_stam`), exact except inside a square of relative size
    `<= 1e-10` at the extraordinary vertex, where values interpolate the exact limit point (the value at
    the vertex is the limit point, the normal there the exact limit normal). Measured in float64: dyadic
    points agree with the limit stencils of the refined vertices to ~1e-15 of the bounding box on all of
    OpenSubdiv's test shapes tried (valences 3 to 64, boundaries, non-quads). Float32 keeps the same
    relative precision near extraordinary vertices (sub-patches are stored as scaled offsets).

    Cost: `jacfwd` with respect to the control points pushes one tangent control table per direction
    (memory `n_directions x n_grids x 17 x d`); prefer `jvp`/`vjp`/`grad`, or `jacrev` for few outputs.

    Bad input (concrete, outside `jit`): chart indices out of range, `u`/`v` outside `[0, 1]` or not finite,
    unequal lengths, points on a hole face (`mesh.holes`, or faces that `boundary="none"` drops) raise
    `InputError`. Inside `jit` (traced input) `u, v` are clamped to `[0, 1]` and chart indices to
    `[0, n_charts - 1]` (documented clamping, derivative 1 at the ends); a point on a hole face raises
    through `equinox.error_if` at run time.

    Not supported (raise `NotImplementedError` at construction, naming the elements): creases and sharp
    corners (semi-sharp or infinite), and charts that no refinement level tiles with exact patches (interior
    vertices with two faces).
    """

    t0_op: StencilOperator
    ev_configs: tuple[jax.Array, ...]
    ev_tables: tuple[jax.Array, ...]
    ev_perms: tuple[jax.Array, ...]
    regular_rows: jax.Array  # (n_regular, 16) int32 rows of T0 holding regular patches' control points
    patch_base: jax.Array  # (n_patches,) int32 first control grid of each patch
    patch_levels: jax.Array  # (n_patches,) int32: n_max of extraordinary patches, 0 for regular ones
    cell_info: jax.Array  # (n_cells,) int32: 4 * patch + rotation of the patch frame in the cell
    chart_info: jax.Array  # (n_charts,) int32: 8 * first cell + log2 of the chart's grid size
    chart_hole: jax.Array  # (n_charts,) bool: charts of hole faces (no surface)
    mesh: Mesh = eqx.field(static=True)
    n_charts: int = eqx.field(static=True)
    chart_level: tuple = eqx.field(static=True)
    has_holes: bool = eqx.field(static=True)

    def __init__(self, mesh: Mesh, *, dtype=None):
        reject_sharp_tags(mesh, "LimitEvaluator: exact evaluation")
        dtype = np.dtype(dtype or jnp.zeros((), dtype=float).dtype)
        meshes, accepted, matrices, chart_level = _build_patches(mesh)
        self.mesh = mesh
        self.n_charts = mesh.n_ptex_faces
        self.chart_level = tuple(int(x) for x in chart_level)

        # Rows of T0: the level-l vertices used by patches, then boundary patches' control points.
        composites = [compose(matrices[:level], mesh.n_vertices) for level in range(len(meshes))]
        used = {}
        for pa in accepted:
            ids = [pa.grid[pa.grid >= 0]]
            ids += [cfg.reshape(-1) for _, cfg in pa.ev_config.values()]
            used[pa.level] = np.union1d(used.get(pa.level, np.zeros(0, np.int64)), np.concatenate(ids))
        level_rows, blocks, offset = {}, [], 0
        for level in sorted(used):
            rows = used[level]
            lookup = np.full(meshes[level].n_vertices, -1, dtype=np.int64)
            lookup[rows] = offset + np.arange(len(rows))
            level_rows[level] = lookup
            blocks.append(composites[level][rows])
            offset += len(rows)
        n_vertex_rows = offset

        # Boundary B-spline patches: 16 control points each (phantom points), as sparse rows over T0.
        b_rows, b_cols, b_vals = [], [], []
        regular_rows, patch_base, patch_levels = [], [], []
        ev_configs, ev_tables, ev_perms, ev_members = [], [], [], []
        n_boundary, n_regular, first_patch = 0, 0, 0
        for pa in accepted:
            lookup = level_rows[pa.level]
            base = np.zeros(len(pa.face), dtype=np.int64)
            levels = np.zeros(len(pa.face), dtype=np.int64)
            rows16 = np.zeros((len(pa.face), 16), dtype=np.int64)
            interior = pa.kind == 0
            rows16[interior] = lookup[pa.grid[interior]]
            perm = _PERMS[pa.rot]  # control grids are stored in their cell's orientation
            bnd = np.flatnonzero(pa.kind == 1)
            if bnd.size:
                side_keys = pa.sides[bnd]
                for key in np.unique(side_keys, axis=0):
                    members = bnd[(side_keys == key).all(axis=1)]
                    e = phantom_matrix(tuple(bool(x) for x in key))
                    grid = pa.grid[members]
                    cols = np.where(grid >= 0, lookup[np.maximum(grid, 0)], 0)
                    rr, ss = np.nonzero(e)
                    out_row = n_boundary + 16 * np.arange(len(members))[:, None] + rr[None]
                    b_rows.append(out_row.reshape(-1))
                    b_cols.append(cols[:, ss].reshape(-1))
                    b_vals.append(np.broadcast_to(e[rr, ss], out_row.shape).reshape(-1))
                    rows16[members] = n_vertex_rows + n_boundary + 16 * np.arange(len(members))[:, None] + np.arange(16)
                    n_boundary += 16 * len(members)
            regular = pa.kind != 2
            rows16 = np.take_along_axis(rows16, perm, axis=1)
            regular_rows.append(rows16[regular])
            base[regular] = n_regular + np.arange(np.count_nonzero(regular))
            n_regular += np.count_nonzero(regular)
            for key, (idx, config) in pa.ev_config.items():
                table = ev_table(*key)
                levels[idx] = table.n_max
                ev_configs.append(lookup[config])
                ev_tables.append(table.table.reshape(-1, table.width))
                # Grids are stored in their cell's orientation: a row permutation per patch.
                ev_perms.append(np.concatenate([_PERMS[pa.rot[idx]], np.full((len(idx), 1), 16)], axis=1))
                ev_members.append((first_patch + idx, table.table.shape[0]))
            patch_base.append(base)
            patch_levels.append(levels)
            first_patch += len(pa.face)
        patch_base = np.concatenate(patch_base)
        vertex_part = sp.vstack(blocks, format="csr") if blocks else sp.csr_array((0, mesh.n_vertices))
        if n_boundary:
            boundary_part = sp.csr_array(
                (np.concatenate(b_vals), (np.concatenate(b_rows), np.concatenate(b_cols))),
                shape=(n_boundary, n_vertex_rows),
            )
            t0 = sp.vstack([vertex_part, boundary_part @ vertex_part], format="csr")
        else:
            t0 = vertex_part
        # Extraordinary sub-patches follow the regular patches in the table of control grids.
        start = n_regular
        for members, n_sub in ev_members:
            patch_base[members] = start + n_sub * np.arange(len(members))
            start += n_sub * len(members)

        # Cells: per chart a 2^depth x 2^depth grid.
        base_face, _ = mesh.ptex_faces()
        start_level = np.where(mesh.face_sizes[base_face] == 4, 0, 1)
        depth = chart_level - start_level
        chart_cells = np.zeros(self.n_charts + 1, dtype=np.int64)
        np.cumsum(4**depth, out=chart_cells[1:])
        cell_patch = np.zeros(chart_cells[-1], dtype=np.int64)
        cell_rot = np.zeros(chart_cells[-1], dtype=np.int64)
        first_patch = 0
        for pa in accepted:
            cells = chart_cells[pa.chart] + pa.cell
            cell_patch[cells] = first_patch + np.arange(len(pa.face))
            cell_rot[cells] = pa.rot
            first_patch += len(pa.face)

        holes = effective_holes(mesh)[base_face]
        self.chart_hole = jnp.asarray(holes)
        self.has_holes = bool(holes.any())
        self.t0_op = StencilOperator.from_scipy(t0, dtype=dtype)
        self.ev_configs = tuple(jnp.asarray(c, dtype=jnp.int32) for c in ev_configs)
        self.ev_tables = tuple(jnp.asarray(t.astype(dtype)) for t in ev_tables)
        self.ev_perms = tuple(jnp.asarray(q, dtype=jnp.int32) for q in ev_perms)
        self.regular_rows = jnp.asarray(np.concatenate(regular_rows).reshape(-1, 16), dtype=jnp.int32)
        self.patch_base = jnp.asarray(patch_base, dtype=jnp.int32)
        self.patch_levels = jnp.asarray(np.concatenate(patch_levels), dtype=jnp.int32)
        self.cell_info = jnp.asarray(4 * cell_patch + cell_rot, dtype=jnp.int32)
        self.chart_info = jnp.asarray(8 * chart_cells[:-1] + depth, dtype=jnp.int32)

    # ------------------------------------------------------------------------------------------ public

    def __call__(self, points, face, u, v) -> jax.Array:
        """Limit positions `(n, d)` at `(face[i], u[i], v[i])`."""
        return self.evaluate(points, face, u, v, derivatives=0)

    def evaluate(self, points, face, u, v, derivatives: int = 1):
        """Positions and partial derivatives w.r.t. `(u, v)`; see the class docstring."""
        if derivatives not in (0, 1, 2):
            raise ValueError(f"derivatives must be 0, 1 or 2, got {derivatives!r}")
        points, face, u, v = self._check(points, face, u, v)
        out = _evaluate_jit(self, points, face, u, v, derivatives)
        if derivatives == 0:
            return out[0]
        if derivatives == 1:
            return LimitFirstDerivatives(*out)
        return LimitSecondDerivatives(*out)

    def normals(self, points, face, u, v) -> jax.Array:
        """Unit normals `(n, 3)`: `du x dv / |du x dv|`."""
        _, du, dv = self.evaluate(points, face, u, v, derivatives=1)
        return safe_normalize(jnp.cross(du, dv))

    def control_table(self, points: jax.Array) -> jax.Array:
        """`(n_grids, 17, d)`: every (sub-)patch (see `patch_sum`), linear in `points`.

        Regular patches first (one each: 16 control points and a zero base point), then `3 n_max + 1`
        per extraordinary patch. This is the per-call precomputation; its cost does not depend on the
        number of points evaluated.
        """
        t0 = self.t0_op(points)
        d = t0.shape[-1]
        regular = t0[self.regular_rows]
        parts = [jnp.concatenate([regular, jnp.zeros_like(regular[:, :1])], axis=1)]
        for config, table, perm in zip(self.ev_configs, self.ev_tables, self.ev_perms):
            local = t0[config]  # (p, W, d)
            grids = jnp.einsum("rw,pwd->prd", table.astype(t0.dtype), local).reshape(len(config), -1, 17, d)
            grids = jnp.take_along_axis(grids, perm[:, None, :, None], axis=2)
            parts.append(grids.reshape(-1, 17, d))
        return jnp.concatenate(parts, axis=0)

    @property
    def n_patches(self) -> int:
        return int(self.patch_base.shape[0])

    # ----------------------------------------------------------------------------------------- private

    def _check(self, points, face, u, v):
        points = jnp.asarray(points)
        if points.ndim != 2 or points.shape[0] != self.mesh.n_vertices:
            raise InputError(
                f"points must have shape (n_vertices, d) = ({self.mesh.n_vertices}, d), got {points.shape}"
            )
        if not jnp.issubdtype(points.dtype, jnp.floating):
            raise InputError(f"points must be floating point, got {points.dtype}")
        traced = any(isinstance(x, jax.core.Tracer) for x in (face, u, v))
        if not traced:
            f = np.asarray(face)
            uu, vv = np.asarray(u), np.asarray(v)
            if f.ndim != 1 or uu.shape != f.shape or vv.shape != f.shape:
                raise InputError(f"face, u, v must be 1-D arrays of equal length, got {f.shape}, {uu.shape}, {vv.shape}")
            if f.size and not np.issubdtype(f.dtype, np.integer):
                raise InputError(f"face must hold integer chart indices, got dtype {f.dtype}")
            bad = np.flatnonzero((f < 0) | (f >= self.n_charts))
            if bad.size:
                raise InputError(
                    f"chart index out of range [0, {self.n_charts}) at {bad.size} point(s): "
                    + list_some([f"point {i}: chart {f[i]}" for i in bad])
                )
            holes = np.flatnonzero(np.asarray(self.chart_hole)[f]) if self.has_holes else []
            if len(holes):
                face_of = self.mesh.ptex_faces()[0]
                raise InputError(
                    f"{len(holes)} point(s) on charts of hole faces (no surface there): "
                    + list_some([f"point {i}: chart {f[i]} (face {face_of[f[i]]})" for i in holes])
                )
            for name, t in (("u", uu), ("v", vv)):
                bad = np.flatnonzero(~np.isfinite(t) | (t < 0) | (t > 1))
                if bad.size:
                    raise InputError(
                        f"{name} outside [0, 1] at {bad.size} point(s): "
                        + list_some([f"point {i}: {name}={t[i]}" for i in bad])
                    )
        dtype = points.dtype
        face = jnp.clip(jnp.asarray(face).astype(jnp.int32), 0, self.n_charts - 1)
        if traced and self.has_holes:
            points = eqx.error_if(points, self.chart_hole[face].any(), "LimitEvaluator: a point lies on a hole face")
        return points, face, _clamp01(jnp.asarray(u, dtype=dtype)), _clamp01(jnp.asarray(v, dtype=dtype))

    def _evaluate(self, table, face, u, v, order):
        dtype = table.dtype
        # Cell of the chart's grid and the patch frame.
        info = self.chart_info[face]
        depth = info & 7
        size = jnp.left_shift(1, depth)
        scale = size.astype(dtype)
        su, sv = u * scale, v * scale
        i = jnp.clip(jnp.floor(jax.lax.stop_gradient(su)).astype(jnp.int32), 0, size - 1)
        j = jnp.clip(jnp.floor(jax.lax.stop_gradient(sv)).astype(jnp.int32), 0, size - 1)
        a = su - i.astype(dtype)
        b = sv - j.astype(dtype)
        cell_info = self.cell_info[jnp.right_shift(info, 3) + i * size + j]
        patch, r = jnp.right_shift(cell_info, 2), cell_info & 3
        rot = jnp.asarray(ROTATIONS, dtype=dtype)[r]  # (n, 6): frame (s, t) from cell (a, b)
        inv = jnp.asarray(INVERSE_ROTATIONS, dtype=dtype)[r]
        s = rot[:, 0] + rot[:, 1] * a + rot[:, 2] * b
        t = rot[:, 3] + rot[:, 4] * a + rot[:, 5] * b

        # Sub-patch of extraordinary patches, chosen in the frame (extraordinary corner at the origin).
        n_max = self.patch_levels[patch]
        m = jax.lax.stop_gradient(jnp.maximum(s, t))
        _, exponent = jnp.frexp(jnp.where(m > 0, m, 1.0))
        level = jnp.where(m > 0, jnp.maximum(1 - exponent, 1), n_max + 1)
        deep = level > n_max
        level = jnp.minimum(level, n_max)
        h = jnp.ldexp(jnp.ones_like(s), -level)
        s_high = jax.lax.stop_gradient(s) >= h
        t_high = jax.lax.stop_gradient(t) >= h
        k = jnp.where(s_high, jnp.where(t_high, 2, 1), 3)
        extraordinary = n_max > 0
        sub = jnp.where(deep, 3 * n_max, 3 * (level - 1) + k - 1)
        sub = jnp.where(extraordinary, sub, 0)
        h = jnp.where(extraordinary, h, 1.0)
        s_shift = jnp.where(extraordinary & ~deep & s_high, 1.0, 0.0)
        t_shift = jnp.where(extraordinary & ~deep & t_high & (k != 1), 1.0, 0.0)
        s_local = s / h - s_shift
        t_local = t / h - t_shift
        # Back to the cell's orientation, in which the control grids are stored: the patch channels are
        # then derivatives in (u, v) directly.
        a_local = inv[:, 0] + inv[:, 1] * s_local + inv[:, 2] * t_local
        b_local = inv[:, 3] + inv[:, 4] * s_local + inv[:, 5] * t_local
        grid = self.patch_base[patch] + sub
        # Materialise the per-point scalars: the fused contractions would otherwise redo the lookups.
        a_local, b_local, grid, h, scale = jax.lax.optimization_barrier((a_local, b_local, grid, h, scale))
        channels = ((0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2))[: (1, 3, 6)[order]]
        out = patch_sum(channels, table, grid, a_local, b_local, h, scale)
        return tuple(out[:, c] for c in range(len(channels)))
