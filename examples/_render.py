"""Small matplotlib helpers shared by the layer examples: a shaded orthographic view of a quad mesh."""

import numpy as np


def pyplot():
    """matplotlib's pyplot with the Agg backend (`pip install 'ccjax[plot]'`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def view(azimuth: float = -50.0, elevation: float = 20.0, up: int = 1) -> np.ndarray:
    """A `(3, 3)` rotation whose rows are the screen x, screen y and toward-the-viewer axes; `up` is the
    world axis drawn upward (Spot is y-up)."""
    a, e = np.radians(azimuth), np.radians(elevation)
    forward = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])  # z-up frame
    right = np.array([-np.sin(a), np.cos(a), 0.0])
    top = np.cross(forward, right)
    frame = np.stack([right, top, forward])
    if up == 1:  # world y-up: swap y and z (a proper rotation: x, z, -y)
        frame = frame[:, [0, 2, 1]] * np.array([1.0, 1.0, -1.0])
    return frame


def draw(ax, points, faces, *, rotation=None, values=None, cmap="viridis", vmin=None, vmax=None,
         colour=(0.85, 0.78, 0.63), edges=False, title=None, extent=None):
    """Draws the polygons `faces (n, k)` of `points (V, 3)` shaded by a light from the viewer's upper left,
    coloured by per-face `values` (with `cmap`) or in `colour`; back faces are culled."""
    from matplotlib import colormaps
    from matplotlib.collections import PolyCollection

    rotation = view() if rotation is None else rotation
    local = np.asarray(points, np.float64) @ rotation.T
    polygons = local[np.asarray(faces)]
    centre = polygons.mean(axis=1)
    normal = np.cross(polygons[:, 2] - polygons[:, 0], polygons[:, -1] - polygons[:, 1])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-30)
    order = np.argsort(centre[:, 2])
    order = order[normal[order, 2] > 0]
    light = np.clip(0.3 + 0.7 * normal[order] @ np.array([-0.3, 0.4, 0.87]), 0.15, 1.0)
    if values is None:
        base = np.broadcast_to(np.asarray(colour, np.float64), (len(order), 3))
    else:
        values = np.asarray(values, np.float64)[order]
        lo = values.min() if vmin is None else vmin
        hi = values.max() if vmax is None else vmax
        base = colormaps[cmap](np.clip((values - lo) / max(hi - lo, 1e-12), 0, 1))[:, :3]
    shaded = np.clip(base * light[:, None], 0, 1)
    ax.add_collection(PolyCollection(polygons[order][:, :, :2], facecolors=shaded,
                                     edgecolors="k" if edges else shaded, linewidths=0.3 if edges else 0.1))
    extent = extent or 1.05 * float(np.abs(local[:, :2] - local[:, :2].mean(0)).max())
    middle = local[:, :2].mean(0)
    ax.set_xlim(middle[0] - extent, middle[0] + extent)
    ax.set_ylim(middle[1] - extent, middle[1] + extent)
    ax.set_aspect("equal")
    ax.axis("off")
    if title:
        ax.set_title(title, fontsize=10)
