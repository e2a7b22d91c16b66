"""Scale-out: worker threads sized to their machine (`threads`) and Ray for `--ray ADDRESS`
(`ray_cluster`), which imports Ray only when called, so the library works without the
`gap[ray]` extra."""
