"""Independent Pinocchio reference for a chain base_link -> tip_link of a URDF.

Written against Pinocchio's own API (not jaxsoft's loader): lock every joint off the
chain, then use forwardKinematics / computeFrameJacobian / computeGeneralizedGravity.

Continuous joints are Pinocchio's unbounded revolute joints, whose configuration is the
pair (cos q, sin q) (nq = 2, nv = 1): :meth:`PinChain.to_pin` maps one angle per joint to
Pinocchio's configuration vector, the only place that representation appears.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin


class PinChain:
    def __init__(self, model, base_link, tip_link):
        body = pin.FrameType.BODY  # a joint may share a link's name
        fb, ft = model.getFrameId(base_link, body), model.getFrameId(tip_link, body)
        jb, jt = model.frames[fb].parentJoint, model.frames[ft].parentJoint
        chain, j = [], jt
        while j != jb:
            chain.append(j)
            j = model.parents[j]
        lock = [j for j in range(1, model.njoints) if j not in chain]
        self.model = pin.buildReducedModel(model, lock, pin.neutral(model)) if lock else model
        self.data = self.model.createData()
        # Per chain joint (in order): its index in Pinocchio's q and whether it is (cos, sin).
        self._q_slots = [(self.model.joints[k].idx_q, self.model.joints[k].nq == 2)
                         for k in range(1, self.model.njoints)]
        self.fb = self.model.getFrameId(base_link, body)
        self.ft = self.model.getFrameId(tip_link, body)
        pin.framesForwardKinematics(self.model, self.data, pin.neutral(self.model))
        self.oMb = self.data.oMf[self.fb].copy()
        # Gravity along -z of the base frame, expressed in the world.
        self.model.gravity.linear = self.oMb.rotation @ np.array([0.0, 0.0, -9.81])

    def to_pin(self, q):
        """One angle (or length) per joint, (n,) -> Pinocchio's configuration (nq,)."""
        q = np.asarray(q, float)
        out = np.zeros(self.model.nq)
        for qi, (iq, unbounded) in zip(q, self._q_slots):
            if unbounded:
                out[iq:iq + 2] = np.cos(qi), np.sin(qi)
            else:
                out[iq] = qi
        return out

    def fk(self, q):
        pin.framesForwardKinematics(self.model, self.data, self.to_pin(q))
        return (self.oMb.inverse() * self.data.oMf[self.ft]).homogeneous

    def jacobian(self, q):
        """Geometric Jacobian of the tip origin, in base-frame axes (rows v, w)."""
        J = pin.computeFrameJacobian(self.model, self.data, self.to_pin(q), self.ft, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        R = self.oMb.rotation.T
        return np.vstack([R @ J[:3], R @ J[3:]])

    def gravity(self, q):
        return pin.computeGeneralizedGravity(self.model, self.data, self.to_pin(q)).copy()
