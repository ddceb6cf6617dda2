"""The physics of wilberviz, importable without the app: ``wilberviz.solver`` (the folder ``solver/``).

Layers, each importing only those above it:

- :mod:`.discretization`: cubic B-splines on a uniform mesh, Gauss rules, sparse assembly;
- :mod:`.parts`: the model parts with one interface of (t, q, u) (:mod:`.parts.base`): the director
  beam and its reference fit, the Cardan rigid body, joints and loads;
- :mod:`.system`: assembles parts into one constrained mechanical system;
- :mod:`.solvers`: generalized-alpha, step-size control, the block-tridiagonal and band LUs, statics
  (they see a system through :mod:`.solvers.contracts` only);
- :mod:`.pendulum`: the Wilberforce pendulum - parameters, bob geometry, the assembled model, its
  static states and model card, the disk cache;
- :mod:`.studies`: what is done with the model - simulation runs, normal modes, the lumped model,
  tuning, signal analysis and closed-form theory.
"""
