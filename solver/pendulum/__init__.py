"""The Wilberforce pendulum of the paper: its parameters with their ranges (:mod:`.params`), the
bob's geometry and mass properties (:mod:`.bob`), the assembled model with its static states and
tuning (:mod:`.model`), the model card of ``wilberviz info`` (:mod:`.model_card`), and the disk cache
of fits and static solutions (:mod:`.cache`)."""
