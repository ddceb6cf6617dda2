"""Studies of the pendulum: time simulations as streams of frames (:mod:`.simulation`), normal modes
of the linearized model (:mod:`.modes`), the lumped two-degree-of-freedom model (:mod:`.lumped`), the
tuning of the nut eccentricity (:mod:`.tune`), signal analysis of runs (:mod:`.analysis`),
closed-form spring theory (:mod:`.theory`), what one run of a study measures (:mod:`.measure`), the
clearance between the coils (:mod:`.clearance`) and how a study hands out its runs (:mod:`.parallel`)."""
