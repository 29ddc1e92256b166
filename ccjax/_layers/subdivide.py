"""`Subdivide(mesh, levels=k)`: `k` levels of Catmull-Clark refinement as an equinox layer.

Built on `SubdivisionOperator` (the composite stencil table, mesh tags baked in) and, for sharpness given
at call time, on `SharpnessRefinement` (per-level stencils whose weights are JAX functions of the
sharpness). Holds the refined faces as an int array leaf, so the output can be rendered or exported.
"""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, Int

from .._errors import InputError
from .._operators.subdivision import SubdivisionOperator, subdivision_operator
from .._refinement.hierarchy import hierarchy
from .._topology.mesh import Mesh
from .batching import check_points_shape, check_values, fold_batch, map_batch
from .sharpness import SharpnessRefinement

__all__ = ["Subdivide", "apply_operator", "sharp_refine", "surface_faces"]


def surface_faces(mesh: Mesh) -> Int[np.ndarray, "n_faces k"]:
    """The faces of `mesh` that produce surface (holes dropped) as one int array: `(n, k)` when all faces
    have `k` corners (every refined level: quads), else the triangles of `mesh.triangles()`."""
    surface = mesh.without_holes()
    sizes = surface.face_sizes
    if len(sizes) and (sizes == sizes[0]).all():
        return surface.face_verts.reshape(-1, int(sizes[0]))
    return surface.triangles()


@eqx.filter_jit
def apply_operator(operator, x):
    """`operator(x)`, compiled once per shape: an eager call then runs one executable, not the primitive's
    gathers one by one."""
    return operator(x)


@eqx.filter_jit
def _refine_folded(refinement: SharpnessRefinement, x, edges, vertices):
    """Compiled once per shape, so eager calls do not dispatch hundreds of small ops."""
    return fold_batch(lambda points: refinement(points, edges, vertices), x)


@eqx.filter_jit
def _refine_mapped(refinement: SharpnessRefinement, x, edges, vertices):
    return map_batch(refinement, x, edges, vertices, sample_ndims=(1, 1))


def sharp_refine(
    refinement: SharpnessRefinement,
    x: Float[Array, "*batch n_vertices d"],
    edge_sharpness: Float[ArrayLike, "*batch n_edges"] | None,
    vertex_sharpness: Float[ArrayLike, "*batch n_vertices"] | None,
    what: str,
) -> Float[Array, "*batch n_fine d"]:
    """Refines `x` with the given sharpness (the cage's tags for the one that is `None`), batched: `x`,
    `edge_sharpness` and `vertex_sharpness` may each carry leading batch axes, which broadcast."""
    x = check_points_shape(x, refinement.n_vertices, what)
    flat = x.ndim == 1
    x = x[:, None] if flat else x
    edges = refinement.edge_tags if edge_sharpness is None else edge_sharpness
    vertices = refinement.vertex_tags if vertex_sharpness is None else vertex_sharpness
    edges = check_values(edges, refinement.n_edges, f"{what}: edge_sharpness", x.dtype)
    vertices = check_values(vertices, refinement.n_vertices, f"{what}: vertex_sharpness", x.dtype)
    if edges.ndim == 1 and vertices.ndim == 1:
        out = _refine_folded(refinement, x, edges, vertices)
    else:
        out = _refine_mapped(refinement, x, edges, vertices)
    return out[:, 0] if flat else out


class Subdivide(eqx.Module):
    """`levels` levels of Catmull-Clark refinement of a fixed cage topology, as an equinox layer.

    `sub = ccjax.Subdivide(mesh, levels=k)` builds the tables on the host once. Then:

    - `sub(x)` with control points `x (n_vertices, d)`, or batched `(*batch, n_vertices, d)`, returns the
      level-`k` points `(*batch, n_fine, d)` (the mesh's own creases and corners baked in);
    - `sub(x, edge_sharpness=s)` with `s (n_edges,)` in `mesh.edges` order (or `(*batch, n_edges)`) refines
      with that sharpness instead of the mesh's edge tags, differentiably in `s`; `vertex_sharpness=`
      `(n_vertices,)` likewise replaces the corner tags (the one not given keeps the mesh's tags);
    - `sub.faces`: `(n_faces_k, 4)` int32, the level-`k` faces that produce surface (holes dropped), in
      `ccjax.hierarchy(mesh, k).mesh` vertex numbering: `ccjax.save_obj(path, ccjax.Mesh(sub.faces),
      sub(x))` exports, `ccjax.surface_area(sub(x), sub.faces)` measures.

    Works under `jit`, `grad`, `jvp`/`vjp`, `jacfwd`/`jacrev`, `vmap`, `lax.scan`, `checkpoint`, in float32 and
    float64 (the output has the dtype of `x`); it is a pytree whose tables are array leaves and whose static
    fields are small ints, so layers of equal topology share compiled code, it can sit inside other equinox
    Modules, and `eqx.tree_serialise_leaves` saves it. Its tables never receive gradients (they are behind
    `stop_gradient`; `eqx.filter_grad` gives them zeros).

    Sharpness: `s <= 0` smooth, `0 < s < 10` semi-sharp, `s >= 10` infinitely sharp, as OpenSubdiv. Values
    equal `ccjax.refine` with the same tags; gradients with respect to `s` are exact away from the integers
    (where the rules change slope) and from `s = 0` (a rule change: edge points take the derivative of the
    positive side there). Boundary edges stay infinitely sharp whatever `s` says (no gradient). Concrete
    negative or non-finite sharpness raises `InputError`; traced negative values count as 0.

    **Attributes:** `operator` (the `SubdivisionOperator`), `sharpness` (the `SharpnessRefinement`, `None` if
    built with `sharpness=False`), `faces`, `levels`.
    """

    operator: SubdivisionOperator
    sharpness: SharpnessRefinement | None
    faces: Int[Array, "n_faces k"]
    levels: int = eqx.field(static=True)

    def __init__(self, mesh: Mesh, levels: int, *, sharpness: bool = True, dtype=None):
        """**Arguments:**

        - `mesh`: the cage's `Mesh` (any polygons, boundaries, holes, creases and corners).
        - `levels`: number of refinement levels `k >= 0`.
        - `sharpness`: whether to build the per-level tables of the sharpness path (`edge_sharpness=` /
          `vertex_sharpness=` at call time); about the size of the level-`k-1` mesh's relations.
        - `dtype`: dtype of the stencil weights on device (default: JAX's default float).
        """
        if not isinstance(mesh, Mesh):
            raise TypeError(f"Subdivide takes a ccjax.Mesh, got {type(mesh).__name__}")
        refinement = hierarchy(mesh, levels)
        self.operator = subdivision_operator(refinement, dtype=dtype)
        self.sharpness = SharpnessRefinement.build(refinement.meshes) if sharpness else None
        self.faces = jnp.asarray(surface_faces(refinement.mesh), dtype=jnp.int32)
        self.levels = refinement.levels

    @property
    def n_vertices(self) -> int:
        """Number of control points."""
        return self.operator.shape[1]

    @property
    def n_fine(self) -> int:
        """Number of level-`k` points."""
        return self.operator.shape[0]

    def __call__(
        self,
        x: Float[ArrayLike, "*batch n_vertices d"],
        edge_sharpness: Float[ArrayLike, "*batch n_edges"] | None = None,
        vertex_sharpness: Float[ArrayLike, "*batch n_vertices"] | None = None,
    ) -> Float[Array, "*batch n_fine d"]:
        """The level-`k` points.

        **Arguments:**

        - `x`: control points `(n_vertices, d)` or `(*batch, n_vertices, d)` (or `(n_vertices,)`).
        - `edge_sharpness`: optional `(n_edges,)` or `(*batch, n_edges)` sharpness in `mesh.edges` order,
          replacing the mesh's edge tags.
        - `vertex_sharpness`: optional `(n_vertices,)` or `(*batch, n_vertices)` corner sharpness, replacing
          the mesh's vertex tags.

        **Returns:** `(*batch, n_fine, d)` refined points, of `x`'s dtype; batch axes of `x` and of the
        sharpness arrays broadcast.
        """
        if edge_sharpness is None and vertex_sharpness is None:
            return apply_operator(self.operator, check_points_shape(x, self.n_vertices, "Subdivide"))
        if self.sharpness is None:
            raise InputError("this Subdivide was built with sharpness=False: it takes no edge/vertex sharpness")
        return sharp_refine(self.sharpness, x, edge_sharpness, vertex_sharpness, "Subdivide")
