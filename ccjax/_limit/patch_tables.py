"""The host tables of `LimitEvaluator`: which patches tile each Ptex chart and where their control points come from.

`patch_tables(mesh)` does all the topology work of exact evaluation, once, in numpy/scipy:

1. Charts are refined adaptively, face by face (a quadtree per chart), until every piece is an exact patch:
   a bicubic B-spline patch (every corner regular, phantom points `2 P0 - P1` beyond boundaries and
   infinitely sharp edges), or a patch with one irregular corner whose rules are stationary (Stam's case, by
   tabulated powers, `stam`). A face is refined further when it is not a quad (level 0), has two or more
   irregular corners, or touches a semi-sharp tag (a sharpness `s` in `(0, 10)` decays and is gone after
   `ceil(s)` levels, Chaikin creasing included; vertex sharpness likewise). Irregular patches are refined
   `isolation` more levels, leaving regular patches around an ever smaller irregular one (the regular ones
   are cheaper to evaluate), up to a level of `ISOLATION_FACES / 4` faces. Only the faces that need it are refined: each level keeps the faces still to
   be refined with two rings of faces around them (`regions`), so deep semi-sharp creases cost patches along
   the crease only.
2. One chain of sparse matrices maps the base control points to the table `T0`: the vertices of every level
   that patches use, level after level (`t0_forward`, applied by a `StencilOperator`).
3. Regular patches are 16 rows of `T0` each (in the orientation of their chart cell) with the sides beyond
   which phantom points replace missing rows; irregular patches are the `W` rows of their configuration and a
   table of `3 n_max + 1` sub-patches shared by every patch of that configuration (`groups`: one group, every
   configuration padded to the widest, so that the device compiles a single loop for them).
4. Per chart, a quadtree of cells: `node_info[node] = 32 first_entry + log2(size)` describes a
   `size x size` grid of entries (a node spans up to 3 levels), `entries[e]` is a leaf
   `32 patch + 8 extra + 2 rotation` (the patch, `log2` of the entries it spans along each side, and the
   quarter turns of its frame in the cell) or a child node `2 node + 1`. Node `c` is the root of chart `c`.
"""

import dataclasses

import numpy as np
import scipy.sparse as sp
from jaxtyping import Bool, Float, Int

from .._errors import list_some
from .._ptex import Frames, PtexCharts
from .._topology.mesh import Mesh, effective_holes
from .patches import (
    CornerClasses,
    Walker,
    classify_corners,
    fan_corners,
    grid_permutations,
    irregular_slots,
    missing_slots,
    regular_grid,
    slot_signatures,
)
from .regions import refine_region, scatter_max
from .stam import irregular_table

__all__ = ["ISOLATION", "ISOLATION_FACES", "IrregularGroup", "PatchTables", "patch_tables"]

ISOLATION = 2  # default extra levels of refinement around irregular patches
ISOLATION_FACES = 1 << 20
"""Isolation stops at a level whose refinement could pass this many faces (4x the level's faces): where
irregular corners are dense (every chart of a triangle mesh has one) each isolation level refines nearly the
whole surface, 4x the faces, for little faster evaluation (icosphere(5): level 4 would hold 2M faces; the cap
makes the build 2.3x faster and evaluation 5% slower)."""
_ROOT_LEVELS = 3  # a quadtree node spans up to 3 levels (64 cells): most charts are one lookup
_MAX_LEVEL = 24  # safety net: semi-sharp tags vanish after 10 levels, irregular corners separate after 2

_PERMS = grid_permutations()
_CENTRE_SLOT = 5  # grid slot (0, 0): always present
_SIDE_SLOTS = (1, 13, 4, 7)  # slots (-1, 0), (2, 0), (0, -1), (0, 2): present iff the side exists


@dataclasses.dataclass(frozen=True)
class IrregularGroup:
    """The irregular patches, their configurations padded to the widest, `W` vertices.

    **Attributes:** `rows (p, W)`, the rows of `T0` of each patch's configuration; `tables (n_slices, 17, W)`
    float64, the sub-patch tables of the group's configurations one after the other; `slice_base (p,)`, the
    first slice of each patch's table; `n_max (p,)`, its deepest level.
    """

    rows: Int[np.ndarray, "p w"]
    tables: Float[np.ndarray, "n_slices 17 w"]
    slice_base: Int[np.ndarray, " p"]
    n_max: Int[np.ndarray, " p"]


@dataclasses.dataclass(frozen=True)
class PatchTables:
    """Everything `LimitEvaluator` puts on the device, as host arrays (see the module docstring).

    **Attributes:**

    - `t0_forward`: scipy CSR matrices whose product (last first) maps the base control points to `T0`.
    - `regular_rows`: `Int[np.ndarray, "n_regular 16"]`, rows of `T0` of each regular patch's control grid, in
      its cell's orientation (missing slots point at a present row; their weight is zero).
    - `regular_sides`: `Int[np.ndarray, "n_regular"]`, bits 0-3: the left, right, bottom, top side (in the
      cell's orientation) is missing, its grid row or column is made of phantom points.
    - `groups`: the `IrregularGroup` (none without irregular patches); irregular patch ids follow the regular
      ones.
    - `node_info`, `entries`: the quadtrees of the charts.
    - `max_depth`: the deepest leaf (levels below its chart's root); `nested`: whether any chart's quadtree has
      more than one node (lookups loop over node levels).
    - `levels`: the deepest refinement level used.
    - `chart_hole`: `Bool[np.ndarray, "n_charts"]`, charts of hole faces (no surface there).
    - `chart_face`: `Int[np.ndarray, "n_charts"]`, the base face of each chart.
    """

    t0_forward: tuple[sp.csr_array, ...]
    regular_rows: Int[np.ndarray, "n_regular 16"]
    regular_sides: Int[np.ndarray, " n_regular"]
    groups: tuple[IrregularGroup, ...]
    node_info: Int[np.ndarray, " n_nodes"]
    entries: Int[np.ndarray, " n_entries"]
    max_depth: int
    nested: bool
    levels: int
    chart_hole: Bool[np.ndarray, " n_charts"]
    chart_face: Int[np.ndarray, " n_charts"]

    @property
    def n_rows(self) -> int:
        """Rows of `T0`."""
        return self.t0_forward[-1].shape[0]

    @property
    def n_regular(self) -> int:
        return len(self.regular_rows)

    @property
    def n_patches(self) -> int:
        return self.n_regular + sum(len(g.rows) for g in self.groups)

    def t0_matrix(self) -> sp.csr_array:
        """`(n_rows, n_vertices)`: the product of `t0_forward`, base control points to `T0`."""
        product = self.t0_forward[0]
        for matrix in self.t0_forward[1:]:
            product = matrix @ product
        return sp.csr_array(product)


@dataclasses.dataclass
class _Accepted:
    """Patches accepted at one level (host arrays over the level's partial mesh)."""

    level: int
    chart: np.ndarray  # (p,)
    depth: np.ndarray  # (p,) levels below the chart's root
    cell: np.ndarray  # (p, 2) cell in the chart's 2^depth grid
    rot: np.ndarray  # (p,) quarter turns of the patch frame in its cell
    grid: np.ndarray | None = None  # regular: (p, 16) vertex ids of the level (-1 for phantom slots)
    missing: np.ndarray | None = None  # regular: (p, 16) phantom slots
    table: object = None  # irregular: the IrregularTable
    config: np.ndarray | None = None  # irregular: (p, W) vertex ids of the level


def patch_tables(mesh: Mesh, isolation: int = ISOLATION) -> PatchTables:
    """The patches tiling every chart of `mesh` and the tables that evaluate them (see the module docstring).

    **Arguments:** `mesh`, the cage (anything `ccjax.refine` accepts); `isolation`, extra levels of
    refinement around irregular patches (`>= 0`).

    **Returns:** a `PatchTables`.
    """
    if isinstance(isolation, bool) or not isinstance(isolation, (int, np.integer)) or isolation < 0:
        raise ValueError(f"isolation must be a non-negative integer, got {isolation!r}")
    charts = PtexCharts(mesh)
    level_mesh, frames = mesh, charts.frames(0)
    pending = np.arange(mesh.n_faces)
    budget = np.full(mesh.n_faces, int(isolation))
    accepted, stencils, level = [], [], 0
    while True:
        if 4 * level_mesh.n_faces > ISOLATION_FACES:
            budget = np.zeros_like(budget)
        classes = classify_corners(level_mesh)
        taken, postponed, records = _classify(level_mesh, classes, frames, pending, budget, level)
        accepted += records
        rejected = pending[~taken]
        if rejected.size == 0:
            break
        if level == _MAX_LEVEL:
            face, _ = mesh.ptex_faces()
            left = np.unique(frames.chart[rejected])
            raise AssertionError(
                f"LimitEvaluator: {left.size} chart(s) not tiled by exact patches after {_MAX_LEVEL} levels "
                f"(charts {list_some(left)}, base faces {list_some(np.unique(face[left]))})"
            )
        child, stencil, kept, children, _ = refine_region(level_mesh, rejected)
        child_frames = charts.frames(1) if level == 0 else frames.children()
        sizes = level_mesh.face_sizes[rejected]
        parent_budget = np.where(postponed[~taken], budget[rejected] - 1, isolation)
        budget = np.full(len(kept), int(isolation))
        budget[children] = np.repeat(parent_budget, sizes)
        level_mesh, frames, pending = child, child_frames.take(kept), children
        stencils.append(stencil)
        level += 1
    return _assemble(mesh, accepted, stencils, level)


def _classify(mesh: Mesh, classes: CornerClasses, frames: Frames, faces, budget, level):
    """Which of `faces` are exact patches. Returns `(taken (k,), postponed (k,), records)`."""
    k = len(faces)
    quad = mesh.face_sizes[faces] == 4
    corner0 = mesh.face_offsets[faces]
    corners = np.where(quad[:, None], corner0[:, None] + np.arange(4)[None], corner0[:, None])
    verts = mesh.face_verts[corners]
    usable = quad & classes.ring_quads[verts].all(axis=1) & classes.stationary[verts].all(axis=1)
    irregular = ~classes.regular[corners]
    n_irregular = irregular.sum(axis=1)
    walker = Walker(mesh, classes.sharp)
    taken = np.zeros(k, dtype=bool)
    postponed = np.zeros(k, dtype=bool)
    records = []
    cells = frames.cells()

    def record(idx, rot, **data):
        f = faces[idx]
        return _Accepted(level, frames.chart[f], frames.depth[f], cells[f], rot % 4, **data)

    r_idx = np.flatnonzero(usable & (n_irregular == 0))
    if r_idx.size:
        grid, sides, ok = regular_grid(walker, corner0[r_idx])
        r_idx, grid, sides = r_idx[ok], grid[ok], sides[ok]
        taken[r_idx] = True
        if r_idx.size:
            records.append(record(r_idx, frames.rot[faces[r_idx]], grid=grid, missing=missing_slots(sides)))

    e_idx = np.flatnonzero(usable & (n_irregular == 1))
    q = np.argmax(irregular[e_idx], axis=1)
    frame = corner0[e_idx] + q
    fan_size = classes.fan_size[frame]
    for size in np.unique(fan_size):
        members = np.flatnonzero(fan_size == size)
        fr = frame[members]
        fan = fan_corners(mesh, classes, classes.fan_start[fr], int(size))
        slots = irregular_slots(walker, fr, fan)
        signature = slot_signatures(mesh, classes, fr, slots, classes.fan_rank[fr])
        first, group = _unique_rows(signature)
        for g in range(len(first)):
            in_group = np.flatnonzero(group == g)
            table = irregular_table(mesh, int(fr[first[g]]), int(size), signature[first[g]])
            if table is None:
                continue
            ok = table.check(slots[in_group])
            in_group = in_group[ok]
            idx = e_idx[members[in_group]]
            wait = budget[faces[idx]] > 0
            postponed[idx[wait]] = True
            now = ~wait
            taken[idx[now]] = True
            if now.any():
                rot = frames.rot[faces[idx[now]]] + q[members[in_group][now]]
                records.append(record(idx[now], rot, table=table, config=slots[in_group[now]][:, table.selection]))
    return taken, postponed, records


def _unique_rows(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`(first, group)`: the first row of each distinct row of `rows (p, k)` and each row's group, by a 64-bit
    hash of the rows (then checked exactly: rows of a group are equal to its first row)."""
    weights = np.random.default_rng(12345).integers(1, 2**62, rows.shape[1], dtype=np.int64)
    with np.errstate(over="ignore"):
        hashes = (rows.astype(np.int64) * weights[None]).sum(axis=1)
    _, first, group = np.unique(hashes, return_index=True, return_inverse=True)
    group = group.reshape(-1)
    if not (rows == rows[first[group]]).all():  # a hash collision: fall back to exact row comparison
        _, first, group = np.unique(rows, axis=0, return_index=True, return_inverse=True)
        group = group.reshape(-1)
    return first, group


def _assemble(mesh: Mesh, accepted: list, stencils: list, levels: int) -> PatchTables:
    """Rows of `T0`, patch tables and quadtrees from the accepted patches of every level."""
    ids = [[np.zeros(0, np.int64)] for _ in range(levels + 1)]
    for a in accepted:
        ids[a.level].append(a.grid[a.grid >= 0] if a.grid is not None else a.config.reshape(-1))
    used = [np.unique(np.concatenate(i)) for i in ids]
    # Rows needed at each level: those used there and those the next level's needed rows are made of.
    needed = [None] * (levels + 1)
    needed[levels] = used[levels]
    for level in range(levels, 0, -1):
        block = stencils[level - 1][needed[level]]
        needed[level - 1] = np.union1d(used[level - 1], np.unique(block.indices))
    t0_forward, offsets = _t0_chain(mesh.n_vertices, stencils, used, needed)

    def t0_rows(level, ids):
        return offsets[level] + np.searchsorted(used[level], ids)

    # Regular patches (cell orientation), then irregular ones grouped by configuration width.
    regular = [a for a in accepted if a.grid is not None]
    irregular = [a for a in accepted if a.grid is None]
    rows, sides, leaves = [], [], []
    n_patches = 0
    for a in regular:
        grid = np.where(a.grid >= 0, a.grid, a.grid[:, [_CENTRE_SLOT]])
        perm = _PERMS[a.rot]
        rows.append(np.take_along_axis(t0_rows(a.level, grid), perm, axis=1))
        missing = np.take_along_axis(a.missing, perm, axis=1)[:, list(_SIDE_SLOTS)]
        sides.append((missing * (1 << np.arange(4))[None]).sum(axis=1))
        leaves.append((a, n_patches + np.arange(len(a.chart))))
        n_patches += len(a.chart)
    # Irregular patches: one group, configurations padded to the widest (one compiled loop on the device;
    # padded columns repeat a row of the configuration and weigh nothing).
    groups = []
    if irregular:
        width = max(a.table.width for a in irregular)
        tables, bases = [], {}
        g_rows, g_base, g_nmax = [], [], []
        slices = 0
        for a in irregular:
            key = id(a.table)
            pad = width - a.table.width
            if key not in bases:
                bases[key] = slices
                tables.append(np.pad(a.table.table, ((0, 0), (0, 0), (0, pad))))
                slices += len(a.table.table)
            g_rows.append(t0_rows(a.level, np.pad(a.config, ((0, 0), (0, pad)), mode="edge")))
            g_base.append(np.full(len(a.chart), bases[key]))
            g_nmax.append(np.full(len(a.chart), a.table.n_max))
            leaves.append((a, n_patches + np.arange(len(a.chart))))
            n_patches += len(a.chart)
        groups.append(IrregularGroup(np.concatenate(g_rows), np.concatenate(tables), np.concatenate(g_base),
                                     np.concatenate(g_nmax)))
    chart = np.concatenate([a.chart for a, _ in leaves])
    depth = np.concatenate([a.depth for a, _ in leaves])
    cell = np.concatenate([a.cell for a, _ in leaves])
    leaf = np.concatenate([32 * ids + 2 * a.rot for a, ids in leaves])
    node_info, entries = _quadtree(mesh.n_ptex_faces, chart, depth, cell, leaf)
    base_face, _ = mesh.ptex_faces()
    return PatchTables(
        t0_forward=tuple(t0_forward),
        regular_rows=np.concatenate(rows).reshape(-1, 16) if rows else np.zeros((0, 16), np.int64),
        regular_sides=np.concatenate(sides) if sides else np.zeros(0, np.int64),
        groups=tuple(groups),
        node_info=node_info,
        entries=entries,
        max_depth=int(depth.max(initial=0)),
        nested=len(node_info) > mesh.n_ptex_faces,
        levels=levels,
        chart_hole=effective_holes(mesh)[base_face],
        chart_face=base_face,
    )


def _t0_chain(n_vertices: int, stencils: list, used: list, needed: list):
    """The chain of matrices base points -> `T0` = (used rows of level 0, of level 1, ...), carrying the used rows
    of coarser levels through the later stages. Returns `(matrices, offsets)`: level `l`'s used rows start at
    `offsets[l]` in `T0`."""
    levels = len(stencils)
    offsets = np.zeros(levels + 2, dtype=np.int64)
    np.cumsum([len(u) for u in used], out=offsets[1:])
    if levels == 0:
        pick = sp.csr_array((np.ones(len(used[0])), (np.arange(len(used[0])), used[0])), shape=(len(used[0]), n_vertices))
        return [pick], offsets
    matrices = []
    n_in, carried = n_vertices, 0  # the input of stage l: carried rows, then level l-1's needed rows
    previous = np.arange(n_vertices)
    for level in range(1, levels + 1):
        prev_needed = needed[level - 1]
        lookup = np.full(int(previous.max(initial=-1)) + 1, -1, dtype=np.int64)
        lookup[previous] = np.arange(len(previous))
        picks = carried + lookup[used[level - 1]]  # level l-1's used rows, kept
        block = stencils[level - 1][needed[level]][:, prev_needed]
        block = sp.csr_array((block.data, block.indices.astype(np.int64), block.indptr), shape=block.shape)
        cols_map = carried + lookup[prev_needed]
        n_carry = carried + len(used[level - 1])
        identity_rows = np.concatenate([np.arange(carried), picks])
        top = sp.csr_array((np.ones(n_carry), (np.arange(n_carry), identity_rows)), shape=(n_carry, n_in))
        bottom = sp.csr_array((block.data, cols_map[block.indices], block.indptr), shape=(block.shape[0], n_in))
        matrices.append(sp.csr_array(sp.vstack([top, bottom], format="csr")))
        n_in, carried, previous = n_carry + block.shape[0], n_carry, needed[level]
    return matrices, offsets


def _quadtree(n_charts: int, chart, depth, cell, leaf, cap: int = _ROOT_LEVELS) -> tuple[np.ndarray, np.ndarray]:
    """`(node_info, entries)` of the charts' quadtrees from their leaves (see the module docstring).

    A node covering a square at depth `D` is a uniform grid at depth `D + k`, `k` the depth of its deepest
    leaf below `D` but at most `cap`: shallower leaves fill every cell they cover, deeper ones hang from child
    nodes. So a chart whose patches are at most `cap` levels deep is one lookup.
    """
    node_depth = np.zeros(n_charts, dtype=np.int64)
    node_origin = np.zeros((n_charts, 2), dtype=np.int64)
    node_of_leaf = chart.astype(np.int64)
    active = np.arange(len(chart))
    infos, entry_parts = [], []
    n_entries, first_node, n_nodes = 0, 0, n_charts
    while active.size:
        count = n_nodes - first_node  # nodes of this generation: first_node .. n_nodes - 1
        local = node_of_leaf[active] - first_node
        k = np.minimum(scatter_max(count, local, depth[active] - node_depth[local], 0), cap)
        size = 1 << k
        first = n_entries + np.concatenate([[0], np.cumsum(size * size)[:-1]]).astype(np.int64)
        gen_entries = np.full(int((size * size).sum()), -1, dtype=np.int64)
        infos.append(32 * first + k)
        kl = k[local]
        below = depth[active] - node_depth[local]  # leaf depth below the node
        # Leaves at most k below the node: fill the 2^(k - below) x 2^(k - below) cells they cover.
        shallow = below <= kl
        for extra in np.unique(kl[shallow] - below[shallow]):
            sel = np.flatnonzero(shallow & (kl - below == extra))
            side = 1 << extra
            origin = (cell[active[sel]] << extra) - (node_origin[local[sel]] << kl[sel, None])
            di, dj = np.meshgrid(np.arange(side), np.arange(side), indexing="ij")
            ii = origin[:, :1] + di.reshape(1, -1)
            jj = origin[:, 1:] + dj.reshape(1, -1)
            slot = (first[local[sel]] - n_entries)[:, None] + ii * size[local[sel], None] + jj
            gen_entries[slot] = (leaf[active[sel]] + 8 * extra)[:, None]
        deep = ~shallow
        new_depth, new_origin = np.zeros(0, np.int64), np.zeros((0, 2), np.int64)
        if deep.any():
            shift = below[deep] - kl[deep]
            ij = (cell[active[deep]] >> shift[:, None]) - (node_origin[local[deep]] << kl[deep, None])
            slot = first[local[deep]] - n_entries + ij[:, 0] * size[local[deep]] + ij[:, 1]
            key, index, inverse = np.unique(slot, return_index=True, return_inverse=True)
            new_nodes = n_nodes + np.arange(len(key))
            gen_entries[key] = 2 * new_nodes + 1
            owner = local[deep][index]
            new_depth = node_depth[owner] + k[owner]
            new_origin = (node_origin[owner] << k[owner][:, None]) + ij[index]
            node_of_leaf[active[deep]] = new_nodes[inverse.reshape(-1)]
        if (gen_entries < 0).any():
            raise AssertionError("a chart cell is covered by no patch")
        entry_parts.append(gen_entries)
        n_entries += len(gen_entries)
        first_node, n_nodes = n_nodes, n_nodes + len(new_depth)
        node_depth, node_origin = new_depth, new_origin
        active = active[deep]
    return np.concatenate(infos), np.concatenate(entry_parts)
