"""Applied loads (scaled by the load factor in statics): on a rigid body and on a beam node.

A couple M on a director triad does the virtual work ``M . dphi`` with the virtual rotation
``dphi = 1/2 sum_i d_i x dd_i``, so its generalized force on d_i is ``1/2 M x d_i``.
"""

from __future__ import annotations

import numpy as np

from ..discretization.assembly import dense_pattern
from .base import Part
from .rigid_body import RigidBodyCardan, skew, spatial_H, spatial_H_derivative


class BodyLoad(Part):
    """A constant force at the centre of mass and a constant couple (inertial frame) on a body."""

    name = "body load"

    def __init__(self, body: RigidBodyCardan, force=(0.0, 0.0, 0.0), moment=(0.0, 0.0, 0.0)):
        self.body = body
        self.force = np.asarray(force, dtype=float)
        self.moment = np.asarray(moment, dtype=float)
        r, c = dense_pattern(3, 3)
        self._pat = (r + 3, c + 3)

    def connections(self):
        return [(self.body, None)]

    def f_load(self, t, q):
        return np.r_[self.force, spatial_H(q[3:6]).T @ self.moment]

    def f_load_q(self, t, q):
        D = np.einsum("jik,j->ik", spatial_H_derivative(q[3:6]), self.moment)
        return self._pat[0], self._pat[1], D.ravel()


class NodeLoad(Part):
    """A constant force on a beam control point's r and a constant couple on its directors."""

    name = "node load"

    def __init__(self, beam, node: int, force=(0.0, 0.0, 0.0), moment=(0.0, 0.0, 0.0)):
        self.beam, self.local = beam, beam.node_dofs(node)
        self.force = np.asarray(force, dtype=float)
        self.moment = np.asarray(moment, dtype=float)
        S = 0.5 * skew(self.moment)
        rows, cols, vals = [], [], []
        for i in range(3):
            o = 3 + 3 * i
            r, c = dense_pattern(3, 3)
            rows.append(r + o)
            cols.append(c + o)
            vals.append(S.ravel())
        self._pat = (np.concatenate(rows), np.concatenate(cols))
        self._vals = np.concatenate(vals)

    def connections(self):
        return [(self.beam, self.local)]

    def f_load(self, t, q):
        d = q[3:12].reshape(3, 3)
        return np.r_[self.force, *(0.5 * np.cross(self.moment, d[i]) for i in range(3))]

    def f_load_q(self, t, q):
        return self._pat[0], self._pat[1], self._vals
