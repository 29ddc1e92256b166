"""Refines the bundled Spot cage three levels in JAX, checks it against the host refinement and writes OBJ + PNG.

Run: `python examples/subdivide_spot.py [out_dir]`.
"""

import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import ccjax


def main(out_dir: str = "out") -> None:
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    mesh, points = ccjax.bundled_cage("spot")
    start = time.perf_counter()
    h = ccjax.hierarchy(mesh, levels=3)  # host: meshes and matrices of levels 0..3
    op = ccjax.subdivision_operator(h)
    print(f"built the level-3 operator {op.shape} with {op.nnz} weights in {time.perf_counter() - start:.2f} s")
    apply = jax.jit(lambda o, x: o(x))
    refined = np.asarray(apply(op, jnp.asarray(points, jnp.float32)))
    _, host = ccjax.subdivide(mesh, points, 3)
    print(f"max |JAX - host| = {np.abs(refined - host).max():.2e}")
    ccjax.save_obj(out / "spot_level3.obj", h.mesh, refined)
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from mpl_toolkits.mplot3d.art3d import Poly3DCollection
    except ImportError:
        print("matplotlib is not installed (pip install ccjax[plot]); skipping the picture")
        return
    fig = plt.figure(figsize=(10, 5))
    for k, (title, m, p) in enumerate([("control cage", mesh, points), ("level 3", h.mesh, refined)]):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        up = p[:, [0, 2, 1]]  # Spot is y-up; matplotlib is z-up
        tris = up[m.triangles()]
        normal = -np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])  # the axis swap flips orientation
        normal /= np.linalg.norm(normal, axis=1, keepdims=True) + 1e-12
        shade = 0.35 + 0.65 * np.clip(normal @ np.array([0.3, -0.5, 0.8]) / 1.0, 0, 1)
        colors = np.clip(shade[:, None] * np.array([0.85, 0.78, 0.63]), 0, 1)
        ax.add_collection3d(Poly3DCollection(tris, facecolors=colors, edgecolor=colors, linewidths=0.2))
        lo, hi = up.min(0), up.max(0)
        ax.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), zlim=(lo[2], hi[2]), title=title)
        ax.set_box_aspect(hi - lo)
        ax.view_init(elev=20, azim=-50)
        ax.set_axis_off()
    fig.savefig(out / "spot_level3.png", dpi=120, bbox_inches="tight")
    print(f"wrote {out / 'spot_level3.obj'} and {out / 'spot_level3.png'}")


if __name__ == "__main__":
    main(*sys.argv[1:])
