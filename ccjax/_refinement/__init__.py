"""Layer 2, host (numpy/scipy): Catmull-Clark rules and refinement.

`rules`: OpenSubdiv's crease rules on arrays; `refine`: one level (child mesh + stencil matrix);
`hierarchy`: several levels, their product, host-side subdivision of positions.
"""
