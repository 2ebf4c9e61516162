"""Synthetic paired pose streams with known X, for tests and benchmarks (NumPy, float64).

``opencv_protocol`` reproduces the data of OpenCV's own hand-eye test
(``modules/calib3d/test/test_calibration_hand_eye.cpp``: ``generatePose`` and
``simulateData``), translated to our frames: the gripper is sensor a in the robot base
frame A, the camera is sensor b in the calibration target's frame B, so
``T_A_a = gripper2base``, ``T_B_b = inv(target2cam)``, ``X = T_a_b = cam2gripper`` and
``T_A_B = target2base``. Like OpenCV's generator, the rotation vector is ``theta * axis``
with each axis component uniform in [-1, 1] (the axis is not normalised), and noise is
added to the rotation-vector components and translations of ``gripper2base`` and of
``target2cam`` (not of their inverses).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from jaxsoft.geometry_np import make_transform, se3_inverse, so3_exp, so3_log


class PosePairs(NamedTuple):
    """Two pose streams of sensors a and b on one rigid body, with the truth."""

    T_A_a: np.ndarray  # (n, 4, 4)
    T_B_b: np.ndarray  # (n, 4, 4)
    X: np.ndarray  # (4, 4) true T_a_b
    T_A_B: np.ndarray  # (4, 4) true relation of the reference frames


def _generate_pose(rng, theta_range, t_range, size):
    """OpenCV's ``generatePose`` with random signs: (size, 4, 4)."""
    axis = rng.uniform(-1.0, 1.0, (size, 3))
    theta = rng.uniform(*theta_range, size) * np.sign(rng.uniform(-1.0, 1.0, size))
    t = rng.uniform(*t_range, (size, 3)) * np.sign(rng.uniform(-1.0, 1.0, (size, 3)))
    return make_transform(so3_exp(theta[:, None] * axis), t)


def _perturb(rng, T, sigma_rot, sigma_t):
    """OpenCV's noise: Gaussian on each rotation-vector component and translation."""
    r = so3_log(T[..., :3, :3]) + rng.normal(0.0, sigma_rot, T.shape[:-2] + (3,))
    return make_transform(so3_exp(r), T[..., :3, 3] + rng.normal(0.0, sigma_t, T.shape[:-2] + (3,)))


def opencv_protocol(rng, n_poses: int = 10, noise: bool = True,
                    sigma_cam=(0.002, 0.005), sigma_gripper=(0.001, 0.001)) -> PosePairs:
    """One trial of OpenCV's hand-eye test: motions 5-45 deg and 0.5-1.5 m, true X with
    10-50 deg and 0.05-0.5 m, noise 0.002 rad / 5 mm on target2cam and 0.001 rad / 1 mm on
    gripper2base (when ``noise``)."""
    X = _generate_pose(rng, np.radians([10.0, 50.0]), (0.05, 0.5), 1)[0]
    T_A_B = _generate_pose(rng, np.radians([5.0, 85.0]), (0.5, 3.5), 1)[0]
    T_A_a = _generate_pose(rng, np.radians([5.0, 45.0]), (0.5, 1.5), n_poses)
    target2cam = se3_inverse(X) @ se3_inverse(T_A_a) @ T_A_B  # T_cam_target = T_b_B
    if noise:
        target2cam = _perturb(rng, target2cam, *sigma_cam)
        T_A_a = _perturb(rng, T_A_a, *sigma_gripper)
    return PosePairs(T_A_a, se3_inverse(target2cam), X, T_A_B)


def tracked_body(rng, T_w_body, X, T_A_B, T_A_w=None, sigma_a=(0.0, 0.0), sigma_b=(0.0, 0.0)) -> PosePairs:
    """Two trackers on a body moving along ``T_w_body`` (n, 4, 4): sensor a at the body frame
    (seen in A = w unless ``T_A_w``), sensor b at ``body X``; B placed by ``T_A_B``.

    Noise (rad, m): each sensor's measured pose is perturbed on the right by a Gaussian
    rotation vector and in position by Gaussian noise in its reference frame (a tracker's
    error: position in the room, orientation of the tracker).
    """
    T_A_w = np.eye(4) if T_A_w is None else T_A_w
    T_A_a = T_A_w @ T_w_body
    T_B_b = se3_inverse(T_A_B) @ T_A_a @ X
    n = T_w_body.shape[0]

    def noisy(T, s):
        R = T[:, :3, :3] @ so3_exp(rng.normal(0.0, s[0], (n, 3)))
        return make_transform(R, T[:, :3, 3] + rng.normal(0.0, s[1], (n, 3)))

    return PosePairs(noisy(T_A_a, sigma_a), noisy(T_B_b, sigma_b), X, T_A_B)
