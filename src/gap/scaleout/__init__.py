"""Scale-out: worker threads sized to their machine, and the Ray backend of `--ray ADDRESS`.

`gap.scaleout.ray_backend` imports Ray only when called, so the library works without the
`gap[ray]` extra.
"""
