"""The limit surface of a Catmull-Clark cage.

- `limit_operator(mesh, levels=k)` / `LimitOperator`: limit positions, tangents and normals at the vertices
  of the level-`k` mesh (`_masks`).
- `LimitEvaluator(mesh)`: exact positions and derivatives at any Ptex `(chart, u, v)` (`_evaluator`,
  `_stam` for extraordinary patches, `_patches` for the host topology, `_patch_kernel` for the device
  contraction).
- `vertex_charts(mesh, level)`: the `(chart, u, v)` of every level-`level` vertex (for tests, sampling and
  initialising parameters).
"""

from ._masks import LimitOperator as LimitOperator
from ._masks import limit_masks as limit_masks
from ._masks import limit_operator as limit_operator
from ._evaluator import LimitEvaluator as LimitEvaluator
from ._evaluator import LimitFirstDerivatives as LimitFirstDerivatives
from ._evaluator import LimitSecondDerivatives as LimitSecondDerivatives
from ._patches import vertex_charts as vertex_charts
