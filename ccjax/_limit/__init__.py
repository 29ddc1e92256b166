"""Layer 5: the limit surface. Host (numpy/scipy): `masks` (limit stencils at vertices), `patches` (patch
topology), `stam` (extraordinary-patch tables). Device (JAX): `patch_kernel` (the per-point contraction),
`evaluator` (`LimitEvaluator`), `limit_operator` (`limit_operator`).
"""
