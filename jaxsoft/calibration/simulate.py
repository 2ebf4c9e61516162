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



class PosePairs(NamedTuple):
    """Two pose streams of sensors a and b on one rigid body, with the truth."""

    T_A_a: np.ndarray  # (n, 4, 4)
    T_B_b: np.ndarray  # (n, 4, 4)
    X: np.ndarray  # (4, 4) true T_a_b
    T_A_B: np.ndarray  # (4, 4) true relation of the reference frames


def rodrigues(r):
    """Rotation matrix of rotation vectors, NumPy float64. (..., 3) -> (..., 3, 3)."""
    r = np.asarray(r, float)
    th = np.linalg.norm(r, axis=-1)[..., None, None]
    K = np.zeros(r.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -r[..., 2], r[..., 1], -r[..., 0]
    K = K - np.swapaxes(K, -1, -2)
    safe = np.where(th > 1e-12, th, 1.0)
    a = np.where(th > 1e-12, np.sin(safe) / safe, 1.0)
    b = np.where(th > 1e-12, (1 - np.cos(safe)) / safe**2, 0.5)
    return np.eye(3) + a * K + b * (K @ K)


def matrix_to_quat_wxyz(R) -> np.ndarray:
    """Unit quaternions (w, x, y, z), w >= 0, of rotation matrices (NumPy, Shepperd's
    method: the largest of the four square roots, so no branch is ill-conditioned)."""
    R = np.asarray(R, float)
    tr = np.trace(R, axis1=-2, axis2=-1)
    d = np.stack([tr, R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]], -1)
    k = np.argmax(d, -1)
    s = np.sqrt(np.maximum(1.0 + 2.0 * np.take_along_axis(d, k[..., None], -1)[..., 0] - tr, 1e-300)) * 2.0
    w21, w02, w10 = R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]
    a01, a02, a12 = R[..., 0, 1] + R[..., 1, 0], R[..., 0, 2] + R[..., 2, 0], R[..., 1, 2] + R[..., 2, 1]
    cand = [np.stack([s / 4, w21 / s, w02 / s, w10 / s], -1), np.stack([w21 / s, s / 4, a01 / s, a02 / s], -1),
            np.stack([w02 / s, a01 / s, s / 4, a12 / s], -1), np.stack([w10 / s, a02 / s, a12 / s, s / 4], -1)]
    q = cand[3]
    for i in range(3):
        q = np.where((k == i)[..., None], cand[i], q)
    q = q * np.where(q[..., :1] < 0, -1.0, 1.0)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def rotvec(R):
    """Rotation vectors (theta in [0, pi]) of rotation matrices (NumPy, float64)."""
    q = matrix_to_quat_wxyz(R)
    n = np.linalg.norm(q[..., 1:], axis=-1, keepdims=True)
    th = 2.0 * np.arctan2(n, q[..., :1])
    return q[..., 1:] * np.where(n > 1e-12, th / np.where(n > 1e-12, n, 1.0), 2.0)


def transform(R, t):
    """(..., 3, 3), (..., 3) -> (..., 4, 4)."""
    R, t = np.asarray(R, float), np.asarray(t, float)
    T = np.zeros(np.broadcast_shapes(R.shape[:-2], t.shape[:-1]) + (4, 4))
    T[..., :3, :3], T[..., :3, 3], T[..., 3, 3] = R, t, 1.0
    return T


def inverse(T):
    """Rigid inverse (NumPy). (..., 4, 4) -> (..., 4, 4)."""
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    return transform(Rt, -(Rt @ T[..., :3, 3:])[..., 0])


def _generate_pose(rng, theta_range, t_range, size):
    """OpenCV's ``generatePose`` with random signs: (size, 4, 4)."""
    axis = rng.uniform(-1.0, 1.0, (size, 3))
    theta = rng.uniform(*theta_range, size) * np.sign(rng.uniform(-1.0, 1.0, size))
    t = rng.uniform(*t_range, (size, 3)) * np.sign(rng.uniform(-1.0, 1.0, (size, 3)))
    return transform(rodrigues(theta[:, None] * axis), t)


def _perturb(rng, T, sigma_rot, sigma_t):
    """OpenCV's noise: Gaussian on each rotation-vector component and translation."""
    r = rotvec(T[..., :3, :3]) + rng.normal(0.0, sigma_rot, T.shape[:-2] + (3,))
    return transform(rodrigues(r), T[..., :3, 3] + rng.normal(0.0, sigma_t, T.shape[:-2] + (3,)))


def opencv_protocol(rng, n_poses: int = 10, noise: bool = True,
                    sigma_cam=(0.002, 0.005), sigma_gripper=(0.001, 0.001)) -> PosePairs:
    """One trial of OpenCV's hand-eye test: motions 5-45 deg and 0.5-1.5 m, true X with
    10-50 deg and 0.05-0.5 m, noise 0.002 rad / 5 mm on target2cam and 0.001 rad / 1 mm on
    gripper2base (when ``noise``)."""
    X = _generate_pose(rng, np.radians([10.0, 50.0]), (0.05, 0.5), 1)[0]
    T_A_B = _generate_pose(rng, np.radians([5.0, 85.0]), (0.5, 3.5), 1)[0]
    T_A_a = _generate_pose(rng, np.radians([5.0, 45.0]), (0.5, 1.5), n_poses)
    target2cam = inverse(X) @ inverse(T_A_a) @ T_A_B  # T_cam_target = T_b_B
    if noise:
        target2cam = _perturb(rng, target2cam, *sigma_cam)
        T_A_a = _perturb(rng, T_A_a, *sigma_gripper)
    return PosePairs(T_A_a, inverse(target2cam), X, T_A_B)


def random_rotation(rng, size=None):
    """Uniform random rotations (normalised Gaussian quaternions). -> (..., 3, 3)."""
    shape = () if size is None else (size,)
    q = rng.normal(size=shape + (4,))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def tracked_body(rng, T_w_body, X, T_A_B, T_A_w=None, sigma_a=(0.0, 0.0), sigma_b=(0.0, 0.0)) -> PosePairs:
    """Two trackers on a body moving along ``T_w_body`` (n, 4, 4): sensor a at the body frame
    (seen in A = w unless ``T_A_w``), sensor b at ``body X``; B placed by ``T_A_B``.

    Noise (rad, m): each sensor's measured pose is perturbed on the right by a Gaussian
    rotation vector and in position by Gaussian noise in its reference frame (a tracker's
    error: position in the room, orientation of the tracker).
    """
    T_A_w = np.eye(4) if T_A_w is None else T_A_w
    T_A_a = T_A_w @ T_w_body
    T_B_b = inverse(T_A_B) @ T_A_a @ X
    n = T_w_body.shape[0]

    def noisy(T, s):
        R = T[:, :3, :3] @ rodrigues(rng.normal(0.0, s[0], (n, 3)))
        return transform(R, T[:, :3, 3] + rng.normal(0.0, s[1], (n, 3)))

    return PosePairs(noisy(T_A_a, sigma_a), noisy(T_B_b, sigma_b), X, T_A_B)
