"""Layer 5: the limit surface.

Host (numpy/scipy): `masks` (limit stencils at vertices), `patches` (patch topology: half-edge walks, control
grids), `stam` (extraordinary-patch tables), `patch_tables` (the evaluator's tables). Device (JAX):
`patch_kernel` (the per-point contraction), `evaluator` (`LimitEvaluator` and its result types),
`limit_operator` (`LimitOperator`, `limit_operator`). Where faces lie in their Ptex charts is `ccjax._ptex`.
"""
