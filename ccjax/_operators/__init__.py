"""Layer 3: sparse stencil operators. `tables` is host-side (numpy: the bucketed device layout); `kernels`
(the JAX primitive), `stencil` (`StencilOperator`), `subdivision` (`subdivision_operator`) and `vectors` run
on device.
"""
