"""Layer 1, host (numpy): polygon-mesh topology and subdivision tags.

`mesh`: the `Mesh` value (faces, tags, derived relations, validation).
"""
