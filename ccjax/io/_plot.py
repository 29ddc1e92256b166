"""Pictures of a fit (matplotlib, the optional `plot` extra): target, initial and fitted surfaces with an
error colour map, and the convergence curve."""

import numpy as np
from scipy.spatial import cKDTree

from .._fit.metrics import limit_surface_mesh, over_holes, point_mesh_distance

__all__ = ["plot_fit", "require_matplotlib", "surface_errors"]


def require_matplotlib():
    """Imports matplotlib with the Agg backend, or raises `ImportError` saying how to install it."""
    try:
        import matplotlib
    except ImportError:
        raise ImportError(
            "plotting needs matplotlib, an optional dependency: pip install 'ccjax[plot]' (or pip install matplotlib)"
        ) from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def surface_errors(mesh, positions, target_points, target_surface=None, *, hole_fill=None, levels: int = 3):
    """What a panel of `plot_fit` shows: the level-`levels` tessellation of the limit surface and each triangle's
    distance to the target (at its centre).

    **Returns:** `(vertices (v, 3), faces (f, 3), distance (f,), rms, hole_share)`: `rms` the area-weighted RMS of
    the distances (each triangle counts by its area, as the area samples of `ccjax.surface_distance` do; an
    unweighted mean over-counts the small triangles of a cage's dense parts, which are where it is farthest: on
    the synthetic hand of `benchmarks/make_unseen_scans.py`, 0.040% against the metric's 0.0157%), leaving out the
    triangles nearer to `hole_fill` (the patches that closed the target's holes) than to the target, whose share
    of the area is `hole_share` (a fit of the bunny, whose base is closed: 2.2% of the area over holes, RMS 0.045%
    without it, 0.164% with it; the metric's 0.043%).
    """
    surface = limit_surface_mesh(mesh, positions, levels)
    vertices, faces = np.asarray(surface.vertices), np.asarray(surface.faces)
    centres = vertices[faces].mean(axis=1)
    distance = _distance_to_target(centres, target_points, target_surface)
    area = np.asarray(surface.area_faces, dtype=np.float64)
    over = over_holes(hole_fill, centres, distance)
    total = max(float(area.sum()), np.finfo(float).tiny)
    kept = np.where(over, 0.0, area)
    rms = float(np.sqrt(np.sum(kept * distance**2) / max(float(kept.sum()), np.finfo(float).tiny)))
    return vertices, faces, distance, rms, float(area[over].sum()) / total


def _distance_to_target(points, target_points, target_surface):
    if target_surface is not None and len(getattr(target_surface, "faces", [])):
        return point_mesh_distance(target_surface, points)
    return cKDTree(target_points).query(points, workers=-1)[0]


def _view_axes(target_points):
    """A projection basis: the principal axes of the target (longest horizontal, smallest toward the viewer)."""
    centred = target_points - target_points.mean(axis=0)
    _, _, axes = np.linalg.svd(centred[:: max(1, len(centred) // 20000)], full_matrices=False)
    # Screen x along the longest axis, screen y as close to world +y (up in most scans) as the axes allow.
    up = int(np.argmax(np.abs(axes[:2, 1]))) if np.abs(axes[:2, 1]).max() > 0.5 else 1
    first, second = axes[1 - up], axes[up]
    first = first * (1.0 if first[np.argmax(np.abs(first))] > 0 else -1.0)
    second = second * (1.0 if second[1] >= 0 else -1.0)
    return np.stack([first, second, np.cross(first, second)])


def _shade(vertices, faces, values, vmax, axes, cmap, ax, centre, extent):
    """Draws triangles projected on `axes[:2]`, coloured by `values` (per face) and Lambert-shaded."""
    from matplotlib.collections import PolyCollection

    local = (vertices - centre) @ axes.T
    tri = local[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-30)
    facing = normal[:, 2] > 0  # toward the viewer (+third axis)
    depth = tri[:, :, 2].mean(axis=1)
    order = np.argsort(depth)
    order = order[facing[order]]
    light = np.clip(0.35 + 0.65 * normal[order] @ np.array([0.3, 0.4, 0.87]), 0.15, 1.0)
    colours = cmap(np.clip(values[order] / vmax, 0.0, 1.0))
    colours[:, :3] *= light[:, None]
    ax.add_collection(
        PolyCollection(tri[order][:, :, :2], facecolors=colours, edgecolors=colours, linewidths=0.15)
    )
    ax.set_xlim(-extent, extent)
    ax.set_ylim(-extent, extent)
    ax.set_aspect("equal")
    ax.axis("off")


def plot_fit(path, mesh, initial_positions, result, target_points, target_surface=None, *, levels: int = 3,
             title: str | None = None, dpi: int = 130):
    """Saves a PNG: target points, initial and fitted limit surfaces coloured by their distance to the target
    (% of the target's diagonal), and the convergence curve (RMS and max distance vs time).

    **Arguments:** output `path`, the cage `mesh`, `initial_positions`, a `FitResult`, the target points and
    optionally its triangle mesh (for exact distances), the tessellation `levels`. The panels' RMS is
    `surface_errors`' (area-weighted, and without the surface over the scan's holes when `result.hole_fill`, as
    `ccjax.fit_scan` gives it, says where they are).
    """
    plt = require_matplotlib()
    from matplotlib import cm
    from matplotlib.colors import Normalize

    targets = np.asarray(target_points, dtype=np.float64)
    diagonal = float(np.linalg.norm(targets.max(axis=0) - targets.min(axis=0)))
    axes = _view_axes(targets)
    centre = targets.mean(axis=0)
    extent = 1.05 * float(np.abs((targets - centre) @ axes[:2].T).max())
    cmap = cm.get_cmap("inferno") if hasattr(cm, "get_cmap") else plt.colormaps["inferno"]

    figure = plt.figure(figsize=(16, 4.6))
    grid = figure.add_gridspec(1, 4, width_ratios=[1, 1, 1, 1.15], wspace=0.08)

    ax = figure.add_subplot(grid[0])
    local = (targets - centre) @ axes.T
    keep = np.argsort(local[:, 2])[:: max(1, len(local) // 30000)]
    ax.scatter(local[keep, 0], local[keep, 1], s=0.3, c=local[keep, 2], cmap="Greys", linewidths=0)
    ax.set_xlim(-extent, extent)
    ax.set_ylim(-extent, extent)
    ax.set_aspect("equal")
    ax.axis("off")
    ax.set_title(f"target\n{len(targets):,} points", fontsize=10)

    # A coarse-to-fine fit (`fit_scan`) starts on `result.initial_mesh` and ends on `result.mesh`.
    initial_mesh = mesh if len(initial_positions) == mesh.n_vertices else result.initial_mesh
    final_mesh = result.mesh if result.mesh is not None and len(result.positions) == result.mesh.n_vertices else mesh
    panels = [("initial", initial_mesh, initial_positions), ("fitted", final_mesh, result.positions)]
    for column, (name, panel_mesh, positions) in enumerate(panels, start=1):
        vertices, faces, distance, rms, hole_share = surface_errors(
            panel_mesh, positions, targets, target_surface, hole_fill=result.hole_fill,
            levels=levels)
        error, rms = 100.0 * distance / diagonal, 100.0 * rms / diagonal
        holes = f"\n({100 * hole_share:.1f}% of the area, over holes, left out)" if hole_share > 0 else ""
        vmax = max(float(np.percentile(error, 99)), 1e-6)
        ax = figure.add_subplot(grid[column])
        _shade(vertices, faces, error, vmax, axes, cmap, ax, centre, extent)
        ax.set_title(f"{name} limit surface\nsurface-to-scan RMS {rms:.3f}% of diagonal{holes}", fontsize=10)
        bar = figure.colorbar(cm.ScalarMappable(norm=Normalize(0, vmax), cmap=cmap), ax=ax, fraction=0.04,
                              pad=0.01, orientation="horizontal")
        bar.set_label("distance to scan (% of diagonal)")

    ax = figure.add_subplot(grid[3])
    history = result.history
    steps = np.arange(len(history.rms))
    ax.semilogy(steps, 100 * np.asarray(history.rms) / diagonal, "o-", ms=3, label="RMS scan-to-surface")
    ax.semilogy(steps, 100 * np.asarray(history.max) / diagonal, "s--", ms=3, label="max scan-to-surface")
    ax.set_xlabel(f"iteration ({history.time[-1]:.1f} s in all, {history.time[1] if len(steps) > 1 else 0:.1f} s "
                  "to the end of the first, compile included)", fontsize=8)
    ax.set_ylabel("% of bounding-box diagonal")
    ax.yaxis.set_label_position("right")
    ax.yaxis.tick_right()
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(f"convergence ({result.method})\n{result.message.split(':')[0]}", fontsize=10)
    if title:
        figure.suptitle(title)
    figure.savefig(path, dpi=dpi, bbox_inches="tight")
    plt.close(figure)
    return path
