"""Solvers that see a constrained system through its functions only (:mod:`.contracts`):
generalized-alpha for index-3 systems (:mod:`.generalized_alpha`) with its step-size control
(:mod:`.step_control`), the LUs of the iteration matrix (:mod:`.blocktri`, :mod:`.linalg`), and static
equilibrium with continuation (:mod:`.statics`)."""
