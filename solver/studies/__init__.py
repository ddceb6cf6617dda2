"""Studies of the pendulum: time simulations as streams of frames (:mod:`.simulation`), normal modes
of the linearized model (:mod:`.modes`), the lumped two-degree-of-freedom model (:mod:`.lumped`), the
tuning of the nut eccentricity (:mod:`.tune`), signal analysis of runs (:mod:`.analysis`) and
closed-form spring theory (:mod:`.theory`)."""
