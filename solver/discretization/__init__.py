"""Discretization: uniform cubic B-spline meshes with their Gauss and reduced rules
(:mod:`.bspline`), and sparse assembly with index maps computed once (:mod:`.assembly`). Nothing here
knows a beam or a pendulum."""
