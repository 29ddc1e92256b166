"""Layer 6: ccjax as a layer of differentiable programs (above the limit surface, below fitting).

`sharpness` (per-level stencils whose weights are JAX functions of edge and vertex sharpness), `subdivide`
(`Subdivide`), `limit_surface` (`LimitSurface`), `geometry` (normals, area, volume, energies, curvature) and
`sharding` (batches over devices). The Modules hold the operators of the lower layers as fields; they add
batching conventions, the refined faces as array leaves and the sharpness path.
"""
