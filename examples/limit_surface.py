"""Spot's exact limit surface, coloured by mean curvature from exact second derivatives.

Run: `python examples/limit_surface.py [output.png] [--grid N]`. Evaluates a grid of `N x N` parameters on
every Ptex chart of Spot's control cage with `ccjax.LimitEvaluator`, computes the mean curvature
`H = (E N - 2 F M + G L) / (2 (E G - F^2))` from the first and second fundamental forms, and renders the
surface (matplotlib, Agg backend) with a diverging colour map.
"""

import argparse

import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # noqa: E402

import ccjax  # noqa: E402


def mean_curvature(r: ccjax.LimitSecondDerivatives) -> np.ndarray:
    """Mean curvature from `evaluate(..., derivatives=2)` (positive where the surface bulges outward)."""
    du, dv, duu, duv, dvv = (np.asarray(a, np.float64) for a in (r.du, r.dv, r.duu, r.duv, r.dvv))
    normal = np.cross(du, dv)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    e, f, g = (du * du).sum(1), (du * dv).sum(1), (dv * dv).sum(1)
    l, m, n = (duu * normal).sum(1), (duv * normal).sum(1), (dvv * normal).sum(1)
    return -(e * n - 2 * f * m + g * l) / (2 * (e * g - f * f))


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("output", nargs="?", default="limit_surface.png")
    parser.add_argument("--grid", type=int, default=16, help="samples per chart side")
    args = parser.parse_args()

    mesh, points = ccjax.bundled_cage("spot")
    evaluator = ccjax.LimitEvaluator(mesh)
    k = args.grid
    x = jnp.asarray(points, jnp.float32)

    def chart_grid(t):
        u, v = np.meshgrid(t, t, indexing="ij")
        charts = np.repeat(np.arange(mesh.n_ptex_faces), len(t) ** 2)
        return charts, np.tile(u.ravel(), mesh.n_ptex_faces), np.tile(v.ravel(), mesh.n_ptex_faces)

    # Quad corners on a (k + 1) x (k + 1) grid per chart; curvature at the quad centres (which avoids the
    # extraordinary vertices themselves, where the curvature is unbounded for valences other than 4).
    position = np.asarray(evaluator(x, *chart_grid(np.linspace(0, 1, k + 1, dtype=np.float32))))
    position = position.reshape(mesh.n_ptex_faces, k + 1, k + 1, 3)
    centres = evaluator.evaluate(x, *chart_grid(((np.arange(k) + 0.5) / k).astype(np.float32)), derivatives=2)
    h = mean_curvature(centres)

    quads = np.stack(
        [position[:, :-1, :-1], position[:, 1:, :-1], position[:, 1:, 1:], position[:, :-1, 1:]], axis=3
    ).reshape(-1, 4, 3)
    limit = np.percentile(np.abs(h), 95)
    colours = plt.get_cmap("coolwarm")(0.5 + 0.5 * np.clip(h / limit, -1, 1))
    # Simple Lambert shading on top of the curvature colours.
    normals = np.cross(quads[:, 2] - quads[:, 0], quads[:, 3] - quads[:, 1])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True) + 1e-12
    light = np.array([0.4, -0.6, 0.7]) / np.linalg.norm([0.4, -0.6, 0.7])
    shade = 0.45 + 0.55 * np.clip(normals @ light, 0, 1)
    colours[:, :3] *= shade[:, None]

    fig = plt.figure(figsize=(8, 7), dpi=120)
    ax = fig.add_subplot(projection="3d")
    ax.add_collection3d(Poly3DCollection(quads, facecolors=colours, edgecolors="none"))
    lo, hi = quads.reshape(-1, 3).min(0), quads.reshape(-1, 3).max(0)
    centre, half = (lo + hi) / 2, (hi - lo).max() / 2
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.view_init(elev=15, azim=-60, vertical_axis="y")
    ax.set_axis_off()
    mappable = plt.cm.ScalarMappable(cmap="coolwarm", norm=plt.Normalize(-limit, limit))
    fig.colorbar(mappable, ax=ax, shrink=0.6, label="mean curvature (exact second derivatives)")
    ax.set_title(f"Spot's limit surface: {mesh.n_ptex_faces} charts x {k}x{k} samples")
    fig.savefig(args.output, bbox_inches="tight")
    print(f"wrote {args.output}: {len(h)} quads, |H| up to {np.abs(h).max():.3g} (colour range +-{limit:.3g})")


if __name__ == "__main__":
    main()
