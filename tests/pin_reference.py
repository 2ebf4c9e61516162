"""Independent Pinocchio reference for a chain base_link -> tip_link of a URDF.

Written against Pinocchio's own API (not jaxsoft's loader): lock every joint off the
chain, then use forwardKinematics / computeFrameJacobian / computeGeneralizedGravity.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin


class PinChain:
    def __init__(self, model, base_link, tip_link):
        fb, ft = model.getFrameId(base_link), model.getFrameId(tip_link)
        jb, jt = model.frames[fb].parentJoint, model.frames[ft].parentJoint
        chain, j = [], jt
        while j != jb:
            chain.append(j)
            j = model.parents[j]
        lock = [j for j in range(1, model.njoints) if j not in chain]
        self.model = pin.buildReducedModel(model, lock, pin.neutral(model)) if lock else model
        self.data = self.model.createData()
        self.fb = self.model.getFrameId(base_link)
        self.ft = self.model.getFrameId(tip_link)
        pin.framesForwardKinematics(self.model, self.data, pin.neutral(self.model))
        self.oMb = self.data.oMf[self.fb].copy()
        # Gravity along -z of the base frame, expressed in the world.
        self.model.gravity.linear = self.oMb.rotation @ np.array([0.0, 0.0, -9.81])

    def fk(self, q):
        pin.framesForwardKinematics(self.model, self.data, q)
        return (self.oMb.inverse() * self.data.oMf[self.ft]).homogeneous

    def jacobian(self, q):
        """Geometric Jacobian of the tip origin, in base-frame axes (rows v, w)."""
        J = pin.computeFrameJacobian(self.model, self.data, q, self.ft, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        R = self.oMb.rotation.T
        return np.vstack([R @ J[:3], R @ J[3:]])

    def gravity(self, q):
        return pin.computeGeneralizedGravity(self.model, self.data, q).copy()
