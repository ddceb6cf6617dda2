"""How well the reference configuration fits the helix (:func:`.reference.fit_reference`): a module
of its own, so that the model card read from the disk cache needs neither the B-splines nor SciPy."""

from dataclasses import dataclass


@dataclass
class FitReport:
    centreline_error: float      # max |r0(xi) - r0*(xi)| on a fine sampling [m]
    director_error: float        # max |d_i(xi) - D_i*(xi)| after the projection [-]
    constraint_residual: float   # max |g| of the weak orthonormality constraints [-]
    projection_iterations: int
