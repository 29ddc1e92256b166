"""Synthetic scans that none of `fit_scan`'s defaults were tuned to (`benchmarks/RESULTS.md`, Scans, 24 Dec
18:50): a genus-3 surface (three smoothly joined tori, 362k triangles), a machined part with sharp edges, a round
hole and a slot (genus 2, 195k), an open height field with two holes (27k), a hand whose four fingers are 0.04 of
the diagonal apart (216k), and the Stanford bunny subdivided once (278k; needs `../shared/data`).

    python benchmarks/make_unseen_scans.py OUT_DIR
    ccjax fit OUT_DIR/genus3.ply -o genus3_cage.obj --faces 1000

Marching cubes of signed distance functions (needs scikit-image: `pip install scikit-image`); the height field has
a little noise.
"""

import os
import sys

import numpy as np
import trimesh
from skimage.measure import marching_cubes
out = sys.argv[1] if len(sys.argv) > 1 else "unseen"
os.makedirs(out, exist_ok=True)


def mc(sdf, lo, hi, n):
    g = [np.linspace(lo[i], hi[i], n) for i in range(3)]
    X, Y, Z = np.meshgrid(*g, indexing="ij")
    v = sdf(X, Y, Z)
    verts, faces, _, _ = marching_cubes(v, 0.0, spacing=tuple((hi[i] - lo[i]) / (n - 1) for i in range(3)))
    m = trimesh.Trimesh(verts + np.asarray(lo), faces[:, ::-1], process=True)
    if m.volume < 0: m.invert()
    return m
def torus(X, Y, Z, cx, R=1.0, r=0.35):
    q = np.sqrt((X - cx) ** 2 + Y ** 2) - R
    return np.sqrt(q ** 2 + Z ** 2) - r
def smin(a, b, k=0.15):
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0, 1); return b * (1 - h) + a * h - k * h * (1 - h)
g3 = lambda X, Y, Z: smin(smin(torus(X, Y, Z, -1.9), torus(X, Y, Z, 0.0)), torus(X, Y, Z, 1.9))
m = mc(g3, (-3.5, -1.5, -0.5), (3.5, 1.5, 0.5), 160); m.export(os.path.join(out, "genus3.ply")); print("genus3", len(m.faces), m.euler_number)
def cad(X, Y, Z):
    box = np.maximum(np.maximum(np.abs(X) - 1.0, np.abs(Y) - 0.6), np.abs(Z) - 0.3)
    cyl = np.sqrt((X - 0.3) ** 2 + Y ** 2) - 0.3
    slot = np.maximum(np.abs(X + 0.55) - 0.15, np.abs(Y) - 0.4)
    return np.maximum(box, -np.minimum(cyl, slot))
m = mc(cad, (-1.2, -0.8, -0.5), (1.2, 0.8, 0.5), 150); m.export(os.path.join(out, "cad.ply")); print("cad", len(m.faces), m.euler_number)
# open height field with two holes
n = 120; x, y = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n), indexing="ij")
z = 0.25 * np.sin(3 * x) * np.cos(2 * y) + 0.1 * x * y
vid = np.arange(n * n).reshape(n, n)
quads = np.stack([vid[:-1, :-1], vid[1:, :-1], vid[1:, 1:], vid[:-1, 1:]], -1).reshape(-1, 4)
cx = 0.5 * (x[:-1, :-1] + x[1:, 1:]).ravel(); cy = 0.5 * (y[:-1, :-1] + y[1:, 1:]).ravel()
keep = ((cx - 0.4) ** 2 + (cy - 0.3) ** 2 > 0.2 ** 2) & ((cx + 0.45) ** 2 + (cy + 0.35) ** 2 > 0.15 ** 2)
quads = quads[keep]; tris = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
rng = np.random.default_rng(0)
V = np.stack([x.ravel(), y.ravel(), z.ravel()], 1) + rng.normal(scale=5e-4, size=(n * n, 3))
m = trimesh.Trimesh(V, tris, process=True); m.remove_unreferenced_vertices(); m.export(os.path.join(out, "open_holes.ply")); print("open", len(m.faces))
def hand(X, Y, Z):
    palm = np.maximum(np.maximum(np.abs(X) - 0.5, np.abs(Y + 0.4) - 0.4), np.abs(Z) - 0.12) - 0.05
    d = palm
    for i, fx in enumerate((-0.36, -0.12, 0.12, 0.36)):
        a = np.array([fx, 0.0]); b = np.array([fx, 0.8 + 0.1 * (i % 2)])
        px, py = X - a[0], Y - a[1]; bx, by = b - a
        t = np.clip((px * bx + py * by) / (bx * bx + by * by), 0, 1)
        d = np.minimum(d, np.sqrt((px - t * bx) ** 2 + (py - t * by) ** 2 + Z ** 2) - 0.1)
    return d
m = mc(hand, (-0.7, -0.95, -0.3), (0.7, 1.05, 0.3), 170); m.export(os.path.join(out, "hand.ply")); print("hand", len(m.faces), m.euler_number)

bunny = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data", "scans", "stanford_bunny", "bun_zipper.ply")
if os.path.exists(bunny):
    m = trimesh.load(bunny, process=False)
    v, f = trimesh.remesh.subdivide(m.vertices, m.faces)
    trimesh.Trimesh(v, f, process=False).export(os.path.join(out, "bunny_sub.ply"))
    print("bunny_sub", len(f))
