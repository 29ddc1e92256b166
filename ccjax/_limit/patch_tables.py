"""The host tables of `LimitEvaluator`: which patches tile each Ptex chart and how to build their control grids.

`patch_tables(mesh)` does all the topology work of exact evaluation, once, in numpy/scipy:

1. Charts are refined adaptively, each chart uniformly: a quad chart stays at level 0 if its face is
   already an exact patch, else it is split into its `2^l x 2^l` level-`l` quads; a non-quad face's
   charts start at level 1. A quad is an exact patch when its one-ring is all quads and either every
   corner is regular (bicubic B-spline patch, with phantom points `2 P0 - P1` beyond smooth boundaries) or
   exactly one corner is extraordinary (Stam's case, see `stam`). Level 1 suffices for all-quad meshes,
   level 2 for meshes with other faces; the 40k-quad torus stays at level 0.
2. One sparse matrix maps the base control points to the table `T0`: the level-`l` vertices that patches
   use, followed by the 16 control points of every boundary B-spline patch.
3. Every patch becomes one or more 17-row grids (16 B-spline control points and a base point, see
   `patch_kernel.patch_sum`), stored in the orientation of the patch's cell: one per regular patch (rows of
   `T0`), `3 n_max + 1` per extraordinary patch (one dense product per configuration, `ev_tables`).
4. Per chart, its cells: a `2^depth x 2^depth` grid of (patch, rotation of the patch frame in the cell).
"""

import dataclasses

import numpy as np
import scipy.sparse as sp
from jaxtyping import Bool, Float, Int

from .._errors import list_some
from .._ptex import Frames, PtexCharts
from .._refinement.hierarchy import compose
from .._refinement.refine import refine
from .._topology.mesh import Mesh, effective_holes
from .masks import reject_sharp_tags
from .patches import (
    EXTRAORDINARY,
    INVALID,
    Walker,
    corner_rank,
    ev_slots,
    grid_permutations,
    phantom_matrix,
    regular_grid,
    vertex_kinds,
)
from .stam import ev_table

__all__ = ["PatchTables", "patch_tables"]

_MAX_LEVEL = 4  # deepest adaptive refinement of a chart

_PERMS = grid_permutations()


@dataclasses.dataclass(frozen=True)
class PatchTables:
    """Everything `LimitEvaluator` puts on the device, as host arrays (see the module docstring).

    **Attributes:**

    - `t0`: `(n_rows, n_vertices)` scipy CSR matrix, base control points -> table `T0`.
    - `regular_rows`: `Int[np.ndarray, "n_regular 16"]`, rows of `T0` holding each regular patch's control
      points, in its cell's orientation.
    - `ev_configs`, `ev_tables`, `ev_perms`: one entry per extraordinary configuration: `(p, W)` rows of `T0`
      of each patch's neighbourhood, the `(n_sub 17, W)` float64 table of its sub-patches, and the `(p, 17)`
      row permutation into each patch's cell orientation.
    - `patch_base`: `Int[np.ndarray, "n_patches"]`, first control grid of each patch.
    - `patch_levels`: `Int[np.ndarray, "n_patches"]`, `n_max` of extraordinary patches, 0 for regular ones.
    - `cell_info`: `Int[np.ndarray, "n_cells"]`, `4 patch + rotation of the patch frame in the cell`.
    - `chart_info`: `Int[np.ndarray, "n_charts"]`, `8 first_cell + log2 of the chart's grid size`.
    - `chart_hole`: `Bool[np.ndarray, "n_charts"]`, charts of hole faces (no surface there).
    - `chart_face`: `Int[np.ndarray, "n_charts"]`, the base face of each chart.
    """

    t0: sp.csr_array
    regular_rows: Int[np.ndarray, "n_regular 16"]
    ev_configs: tuple[Int[np.ndarray, "p w"], ...]
    ev_tables: tuple[Float[np.ndarray, "r w"], ...]
    ev_perms: tuple[Int[np.ndarray, "p 17"], ...]
    patch_base: Int[np.ndarray, " n_patches"]
    patch_levels: Int[np.ndarray, " n_patches"]
    cell_info: Int[np.ndarray, " n_cells"]
    chart_info: Int[np.ndarray, " n_charts"]
    chart_hole: Bool[np.ndarray, " n_charts"]
    chart_face: Int[np.ndarray, " n_charts"]


def patch_tables(mesh: Mesh) -> PatchTables:
    """The patches tiling every chart of `mesh` and the tables that evaluate them (see the module docstring).

    **Arguments:** `mesh`, the cage.

    **Returns:** a `PatchTables`.

    Raises `NotImplementedError` for creases and sharp corners, and for charts that no refinement up to
    level 4 tiles with exact patches, naming them.
    """
    reject_sharp_tags(mesh, "LimitEvaluator: exact evaluation")
    meshes, accepted, matrices, chart_level = _build_patches(mesh)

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

    cell_info, chart_info = _cells(mesh, accepted, chart_level)
    base_face, _ = mesh.ptex_faces()
    return PatchTables(
        t0=t0,
        regular_rows=np.concatenate(regular_rows).reshape(-1, 16),
        ev_configs=tuple(ev_configs),
        ev_tables=tuple(ev_tables),
        ev_perms=tuple(ev_perms),
        patch_base=patch_base,
        patch_levels=np.concatenate(patch_levels),
        cell_info=cell_info,
        chart_info=chart_info,
        chart_hole=effective_holes(mesh)[base_face],
        chart_face=base_face,
    )


def _cells(mesh: Mesh, accepted: list, chart_level: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`(cell_info (n_cells,), chart_info (n_charts,))`: per chart a `2^depth x 2^depth` grid of cells."""
    base_face, _ = mesh.ptex_faces()
    start_level = np.where(mesh.face_sizes[base_face] == 4, 0, 1)
    depth = chart_level - start_level
    chart_cells = np.zeros(mesh.n_ptex_faces + 1, dtype=np.int64)
    np.cumsum(4**depth, out=chart_cells[1:])
    cell_patch = np.zeros(chart_cells[-1], dtype=np.int64)
    cell_rot = np.zeros(chart_cells[-1], dtype=np.int64)
    first_patch = 0
    for pa in accepted:
        cells = chart_cells[pa.chart] + pa.cell
        cell_patch[cells] = first_patch + np.arange(len(pa.face))
        cell_rot[cells] = pa.rot
        first_patch += len(pa.face)
    return 4 * cell_patch + cell_rot, 8 * chart_cells[:-1] + depth


# ------------------------------------------------------------------------------------------- patches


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
    extraordinary = np.zeros(p, dtype=bool)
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
        extraordinary[idx[ok]] = True
        ev_config[(b, nf, pos, mesh.boundary)] = (idx[ok], slots[ok][:, table.selection])
    info = dict(grid=grid, sides=sides, rot=rot, extraordinary=extraordinary, ev_config=ev_config)
    return valid, info


def _build_patches(mesh: Mesh, max_level: int = _MAX_LEVEL):
    """Refines charts until each is tiled by exact patches.

    **Returns:** `(meshes, patches, matrices, chart_level)`: the meshes of levels `0..l`, the accepted `_Patches`
    of every level, the per-level stencil matrices and `chart_level (n_charts,)`, the level tiling each chart.
    """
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
            kinds = np.where(info["extraordinary"][sel], 2, np.where(info["sides"][sel].all(axis=1), 0, 1))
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
