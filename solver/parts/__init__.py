"""Model parts, each exposing the same few functions of (t, q, u) (:mod:`.base`): the constrained
director beam (paper eqs. (2)-(4), :mod:`.beam` with its compiled kernels) and the least-squares fit of
its reference configuration (:mod:`.reference`), the rigid body in Cardan angles (:mod:`.rigid_body`),
frames, rigid connections and prescribed coordinates (:mod:`.joints`), and loads (:mod:`.loads`)."""
