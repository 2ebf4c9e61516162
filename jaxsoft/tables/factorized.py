"""The joint grid as a product: prefix (joints 0..k-1) x suffix (joints k..n-1).

Every configuration of a joint grid pairs one prefix of the first k joints with one
suffix of the others, and every per-configuration quantity the table needs is a sum of
products of a prefix feature and a suffix feature (with A the frame of joint k-1 after
its motion, ``T_a_e = T_a_A T_A_e``):

- tip position ``p_e = R_A p_B + p_A`` and tip quaternion ``q_e = q_A (x) q_B``;
- gravity torques (Eq. 4.5's ``tau_g``) and the torques ``tau_1`` for 1 N up at the tip
  (Eq. 4.4), because gravity is ``-z`` of the base, i.e. the fixed row ``R_A[2]`` seen
  from A;
- ``det(J J^T)`` (Eq. 4.1): it does not change when J is expressed in another frame or
  about another reference point, so we take frame A and its origin, where the prefix
  columns depend only on the prefix and the suffix columns only on the suffix; then
  Cauchy-Binet over 6-column subsets and Laplace's expansion along the prefix columns
  make each determinant a dot product of prefix minors and suffix minors.

So a block of B prefixes times all S suffixes is a handful of small matrix products
(B, T) @ (T, S), computed once per prefix and per suffix instead of once per
configuration (a tree of partial products over the joints, taken to its end); only the rotation
vector, the bins and the payload's min/divide remain per configuration.

The features are computed here in NumPy float64 (a few thousand vectorised operations on
at most a few thousand prefixes or suffixes at a time): jitting them took 6-14 s of XLA
compile for well under a second of work.
"""

from __future__ import annotations

import itertools
from typing import NamedTuple

import numpy as np

from jaxsoft.geometry_np import axis_angle_quat, matrix_to_quat, quat_mul, skew
from jaxsoft.kinematics import GRAVITY
from jaxsoft.robot.model import Robot


class Layout(NamedTuple):
    """Static description of the bilinear outputs: (name, width of its feature segment)."""

    names: tuple
    widths: tuple

    @property
    def offsets(self) -> tuple:
        return tuple(int(x) for x in np.concatenate([[0], np.cumsum(self.widths)]))


def split_point(n: int) -> int:
    """Where to split an n-joint chain: the middle for 6-row Jacobians (both halves' minors
    stay <= 4x4), after the first joint for position-only arms (n < 6), whose
    determinants are then at most linear in the prefix (see :func:`_position_minors`)."""
    return n // 2 if n >= 6 else min(1, n)


def sub_robot(robot: Robot, start: int) -> Robot:
    """The chain of joints start..n-1 as a robot whose base is frame A (joint start-1)."""
    sl = slice(start, None)
    return robot.replace(T_prev_joint=robot.T_prev_joint[sl], axis=robot.axis[sl], q_min=robot.q_min[sl],
                         q_max=robot.q_max[sl], tau_max=robot.tau_max[sl], mass=robot.mass[sl],
                         com=robot.com[sl], inertia=robot.inertia[sl],
                         joint_names=robot.joint_names[sl], prismatic=robot.prismatic[sl],
                         continuous=robot.continuous[sl])


def _cross(a, b):
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                      a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                      a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], -1)


def _minors(cols):
    """Memoised determinants of square sub-matrices of a matrix given as cols[c][r] (N,)."""
    cache = {}

    def det(rows: tuple, cs: tuple):
        if not rows:
            return None  # the empty determinant is 1 (handled by callers)
        key = (rows, cs)
        if key not in cache:
            if len(rows) == 1:
                cache[key] = cols[cs[0]][rows[0]]
            else:
                acc = 0.0
                for t, r in enumerate(rows):
                    sub = det(rows[:t] + rows[t + 1:], cs[1:])
                    term = cols[cs[0]][r] * sub
                    acc = acc + term if t % 2 == 0 else acc - term
                cache[key] = acc
        return cache[key]

    return det


class Chain(NamedTuple):
    """Frames of a chain for N configurations, in the chain's base frame (float64):
    R (N, m, 3, 3), p (N, m, 3) of each joint after its motion, z (N, m, 3) joint axes,
    c (N, m, 3) centres of mass, and the tip's R_e, p_e, quaternion q_e."""

    R: np.ndarray
    p: np.ndarray
    z: np.ndarray
    c: np.ndarray
    R_e: np.ndarray
    p_e: np.ndarray
    q_e: np.ndarray


def chain_frames(robot: Robot, q, tip: bool = True) -> Chain:
    """Forward kinematics of all joints, in NumPy (same chain as kinematics.joint_frames).

    The tip quaternion is composed along the chain (constant placements times joint
    half-angle quaternions), so it never goes through a matrix-to-quaternion branch.
    q: (N, m) -> :class:`Chain`. ``tip=False`` stops at the last joint (a prefix).
    """
    q = np.asarray(q, np.float64)
    N, m = q.shape
    Tp = np.asarray(robot.T_prev_joint, np.float64)
    axis = np.asarray(robot.axis, np.float64)
    com = np.asarray(robot.com, np.float64)
    qc = matrix_to_quat(Tp[:, :3, :3])
    R = np.broadcast_to(np.eye(3), (N, 3, 3))
    p = np.zeros((N, 3))
    quat = np.broadcast_to(np.array([1.0, 0, 0, 0]), (N, 4))
    Rs, ps, zs, cs = [], [], [], []
    for j in range(m):
        p = p + R @ Tp[j, :3, 3]
        R = R @ Tp[j, :3, :3]
        quat = quat_mul(quat, qc[j])
        a = axis[j]
        if robot.prismatic[j]:
            p = p + (R @ a) * q[:, j:j + 1]
        else:
            # Rodrigues about the fixed unit axis: K and K K are shared by every row.
            K = skew(a)
            s, c = np.sin(q[:, j])[:, None, None], np.cos(q[:, j])[:, None, None]
            R = R @ (np.eye(3) + s * K + (1 - c) * (K @ K))
            quat = quat_mul(quat, axis_angle_quat(a, q[:, j]))
        Rs.append(R), ps.append(p), zs.append(R @ a), cs.append(R @ com[j] + p)
    if tip:
        Tt = np.asarray(robot.T_last_tip, np.float64)
        p_e, R_e = p + R @ Tt[:3, 3], R @ Tt[:3, :3]
        quat = quat_mul(quat, matrix_to_quat(Tt[:3, :3]))
    else:
        p_e, R_e = p, R
    st = (lambda x: np.stack(x, 1)) if m else (lambda x: np.zeros((N, 0, 3)))
    return Chain(np.stack(Rs, 1) if m else np.zeros((N, 0, 3, 3)), st(ps), st(zs), st(cs),
                 np.broadcast_to(R_e, (N, 3, 3)), np.broadcast_to(p_e, (N, 3)), np.broadcast_to(quat, (N, 4)))


def prefix_terms(robot: Robot, k: int, q_pre):
    """Prefix features of every output, (P, sum of widths), for prefixes q_pre (P, k)."""
    n = robot.n_joints
    q_pre = np.asarray(q_pre, np.float64).reshape(-1, k)
    dtype = np.float64
    P = q_pre.shape[0]
    mass = np.asarray(robot.mass, dtype)
    m_suf = np.sum(mass[k:])
    g = GRAVITY
    ch = chain_frames(robot, q_pre, tip=False)
    R_A, p_A, q_A = ch.R_e, ch.p_e, ch.q_e
    z, o, c = ch.z, ch.p, ch.c
    one = np.ones((P, 1), dtype)
    segs = []
    # tip position: [R_A[x], p_A[x]] . [p_B, 1]
    for x in range(3):
        segs.append(np.concatenate([R_A[:, x, :], p_A[:, x:x + 1]], -1))
    # tip quaternion: q_A . (permuted, signed q_B)
    segs += [q_A] * 4

    def gravity(i):  # prefix joint i's gravity torque factors
        zi, oi = z[:, i], o[:, i]
        M_i = np.sum(mass[i:])
        if robot.prismatic[i]:
            return np.concatenate([np.zeros((P, 3), dtype), (g * M_i * zi[:, 2])[:, None]], -1)
        C_pre = np.einsum("j,njx->nx", mass[i:k], c[:, i:k])
        lever = C_pre - M_i * oi
        const = g * ((zi[:, 0] * lever[:, 1] - zi[:, 1] * lever[:, 0])
                     + m_suf * (zi[:, 0] * p_A[:, 1] - zi[:, 1] * p_A[:, 0]))
        lin = g * (zi[:, 0:1] * R_A[:, 1, :] - zi[:, 1:2] * R_A[:, 0, :])
        return np.concatenate([lin, const[:, None]], -1)

    def unit_force(i):  # prefix joint i's torque factors for 1 N upward at the tip, tau_1 = J^T e_z
        zi, oi = z[:, i], o[:, i]
        if robot.prismatic[i]:
            return np.concatenate([np.zeros((P, 3), dtype), zi[:, 2:3]], -1)
        lin = zi[:, 0:1] * R_A[:, 1, :] - zi[:, 1:2] * R_A[:, 0, :]
        const = zi[:, 0] * (p_A[:, 1] - oi[:, 1]) - zi[:, 1] * (p_A[:, 0] - oi[:, 0])
        return np.concatenate([lin, const[:, None]], -1)

    # A suffix joint's prefix factor is A's z row (the world z in frame A), scaled by g for gravity.
    segs += [gravity(i) if i < k else g * R_A[:, 2, :] for i in range(n)]
    segs += [unit_force(i) if i < k else R_A[:, 2, :] for i in range(n)]
    # manipulability determinants: prefix factors of every term
    if k:
        Rt = np.swapaxes(R_A, -1, -2)
        zA = np.einsum("nab,njb->nja", Rt, z)
        oA = np.einsum("nab,njb->nja", Rt, o - p_A[:, None, :])
        det = _minors(_jacobian_cols(robot, zA, oA, range(k)))

    def minor(t):
        _, sign, rows, cols, _, _ = t
        return sign * det(rows, cols) if rows else sign * one[:, 0]

    def pos1(t):  # prefix column c of a position-only Jacobian: [z, -(z x o)]
        _, c, _ = t
        zc, oc = zA[:, c], oA[:, c]
        if robot.prismatic[c]:
            zero = np.zeros_like(zc[:, 0])
            return [zero, zero, zero, zc[:, 0], zc[:, 1], zc[:, 2]]
        zo = _cross(zc, oc)
        return [zc[:, 0], zc[:, 1], zc[:, 2], -zo[:, 0], -zo[:, 1], -zo[:, 2]]

    segs += _det_segments(n, k, minor, pos1)
    return np.ascontiguousarray(np.concatenate(segs, -1), np.float32)


def _det_segments(n: int, k: int, minor, pos1) -> list:
    """One side's factors of the determinant terms (:func:`det_terms`), one (N, width)
    block per determinant: ``minor(term)`` gives a "minor" term's (N,) factor,
    ``pos1(term)`` a "pos1" term's six (N,) factors. The prefix and the suffix side share
    this walk so that their features stay in the same order (the bilinear product pairs
    them by position)."""
    segs = []
    for terms in det_terms(n, k):
        vals = []
        for t in terms:
            if t[0] == "minor":
                vals.append(minor(t))
            else:
                vals += pos1(t)
        segs.append(np.stack(vals, -1))
    return segs


def det_terms(n: int, k: int) -> list:
    """The determinants whose squares sum to det(J J^T), as sums of prefix x suffix terms.

    Cauchy-Binet: det(J J^T) = sum over row-count-sized column subsets C of det(J_C)^2.
    6 rows (n >= 6): Laplace along C's prefix columns (a of them): det(J_C) =
    sum over row sets I (|I| = a) of (-1)^(sum I + a + a(a+1)/2) det(P[I, Cp]) det(S[~I, Cs]);
    term ("minor", sign, I, Cp, ~I, Cs). Position rows (n < 6, k <= 1): a column subset
    holding prefix column 0 gives det[p, s1, s2] = z.(p_B x X) - (z x o).X with
    X = s1 x s2: term ("pos1", 0, (s1, s2)), 6 features; others are suffix-only minors.
    Column indices are local to their side (suffix columns count from 0).
    """
    rows = 6 if n >= 6 else 3
    out = []
    for C in itertools.combinations(range(n), rows):
        cp = tuple(j for j in C if j < k)
        cs = tuple(j - k for j in C if j >= k)
        a = len(cp)
        terms = []
        if rows == 3 and a:
            if a > 1:
                raise ValueError("position-only Jacobians need the split after at most one joint")
            terms.append(("pos1", cp[0], cs))
        else:
            for I in itertools.combinations(range(rows), a):
                sign = -1.0 if (sum(I) + a + a * (a + 1) // 2) % 2 else 1.0
                comp = tuple(r for r in range(rows) if r not in I)
                terms.append(("minor", sign, I, cp, comp, cs))
        out.append(terms)
    return out


def feature_layout(n: int, k: int) -> Layout:
    """Names and feature widths of the bilinear outputs, in the order the terms are built."""
    names, widths = ["px", "py", "pz", "qw", "qx", "qy", "qz"], [4, 4, 4, 4, 4, 4, 4]
    names += [f"tau_g{i}" for i in range(n)] + [f"tau_1{i}" for i in range(n)]
    widths += [4 if i < k else 3 for i in range(n)] * 2
    for j, terms in enumerate(det_terms(n, k)):
        names.append(f"det{j}")
        widths.append(sum(6 if t[0] == "pos1" else 1 for t in terms))
    return Layout(tuple(names), tuple(widths))


def _jacobian_cols(robot, zA, oA, cp):
    """Jacobian columns ``cp`` of ``robot`` (axes zA, origins oA (N, J, 3), both in frame A;
    about A's origin) as cols[c][r] (N,) arrays: the prefix's, or a sub-robot's suffix."""
    out = []
    for j in cp:
        zj, oj = zA[:, j], oA[:, j]
        if robot.prismatic[j]:
            v, w = zj, np.zeros_like(zj)
        else:
            v, w = _cross(oj, zj), zj  # z x (0 - o) = o x z
        out.append([v[:, 0], v[:, 1], v[:, 2], w[:, 0], w[:, 1], w[:, 2]])
    return out


def suffix_terms(robot: Robot, k: int, q_suf):
    """Suffix features of every output, (S, sum of widths), for suffixes q_suf (S, n-k)."""
    n = robot.n_joints
    sub = sub_robot(robot, k)
    q_suf = np.asarray(q_suf, np.float64).reshape(-1, n - k)
    dtype = np.float64
    S = q_suf.shape[0]
    ch = chain_frames(sub, q_suf)  # in frame A
    R_B, p_B, q_B = ch.R_e, ch.p_e, ch.q_e
    z, o, c = ch.z, ch.p, ch.c
    mass = np.asarray(robot.mass, dtype)[k:]
    one = np.ones((S, 1), dtype)
    pB1 = np.concatenate([p_B, one], -1)
    b0, b1, b2, b3 = (q_B[:, i] for i in range(4))
    segs = [pB1] * 3
    # Hamilton product q_A (x) q_B, component by component
    segs += [np.stack([b0, -b1, -b2, -b3], -1), np.stack([b1, b0, b3, -b2], -1),
             np.stack([b2, -b3, b0, b1], -1), np.stack([b3, b2, -b1, b0], -1)]
    cbar = np.einsum("j,njx->nx", mass, c)
    cbar1 = np.concatenate([cbar, one], -1)

    def gravity(li):  # suffix joint li's torque factor from the masses after it
        M_i = np.sum(mass[li:])
        if sub.prismatic[li]:
            return M_i * z[:, li]
        C_i = np.einsum("j,njx->nx", mass[li:], c[:, li:])
        return _cross(z[:, li], C_i - M_i * o[:, li])

    def unit_force(li):  # suffix joint li's torque factor from 1 N at the tip
        return z[:, li] if sub.prismatic[li] else _cross(z[:, li], p_B - o[:, li])

    # A prefix joint's suffix factor is the suffix's mass centre (gravity) or tip (unit force).
    segs += [cbar1 if i < k else gravity(i - k) for i in range(n)]
    segs += [pB1 if i < k else unit_force(i - k) for i in range(n)]
    # Jacobian columns of the suffix: about A's origin (6 rows) or the tip (position only)
    if n >= 6:
        cols = _jacobian_cols(sub, z, o, range(n - k))
    else:
        cols = []
        for li in range(n - k):
            zj, oj = z[:, li], o[:, li]
            v = zj if sub.prismatic[li] else _cross(zj, p_B - oj)
            cols.append([v[:, 0], v[:, 1], v[:, 2]])
    det = _minors(cols)

    def minor(t):
        _, _, _, _, rows, cs = t
        return det(rows, cs) if rows else one[:, 0]

    def pos1(t):
        _, _, (s1, s2) = t
        X = _cross(np.stack(cols[s1], -1), np.stack(cols[s2], -1))
        pX = _cross(p_B, X)
        return [pX[:, 0], pX[:, 1], pX[:, 2], X[:, 0], X[:, 1], X[:, 2]]

    segs += _det_segments(n, k, minor, pos1)
    return np.ascontiguousarray(np.concatenate(segs, -1), np.float32)
