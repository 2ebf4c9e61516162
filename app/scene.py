"""The 3D scene of the planner: arms at their bases with their link geometry, the object
and its poses, the tip targets coloured by status, grasp frames, gizmos, the IK check's
moves and a workspace point cloud. Drawing only: what the gizmos do is wired elsewhere.

Scene tree (viser node names)::

    /floor                  grid under the lowest part of the scene
    /arms/<i>               frame at the base T_w_a of arm i
    /arms/<i>/parts/<j>     its link geometry, posed at the arm's joint configuration
    /arms/<i>/table         its workspace point cloud (base frame), when shown
    /object                 the object at the current pose of the path
    /path/...               object poses (axes), the path line, per-arm tip targets
    /grasps/<i>             arm i's grasp frame on the object at the current pose
    /gizmos/...             transform controls: base<i>, grasp<i>, start, end, center
    /moves/<i>              what the IK check moved (from the GA's base to the final one)
"""

from __future__ import annotations

import numpy as np

from jaxsoft.geometry_np import matrix_to_quat

from jaxsoft.placement import PoseStatus

# Pose status colours: reached directly green, through neighbours amber (lighter for the
# inner ring), penalised red (darker outside the table).
_COLORS = {PoseStatus.DIRECT: (40, 170, 70), PoseStatus.FACE: (235, 190, 40), PoseStatus.EDGE: (240, 150, 30),
           PoseStatus.CORNER: (235, 110, 40), PoseStatus.PENALTY: (210, 40, 40), PoseStatus.OUTSIDE: (150, 30, 30)}
STATUS_COLORS = np.array([_COLORS[s] for s in sorted(PoseStatus)], np.uint8)
STATUS_LEGEND = ("tip targets: green reached directly, amber through neighbour bins (face, edge, corner), "
                 "red penalised, grey not optimised yet")
UNKNOWN_COLOR = (120, 130, 150)  # no result yet
ARM_ACCENTS = [(30, 120, 220), (220, 90, 30), (130, 60, 200), (20, 160, 160), (200, 40, 120), (90, 140, 40)]
OBJECT_COLOR = (110, 80, 50)


def wxyz(T) -> np.ndarray:
    """The (w, x, y, z) quaternion of a pose's rotation."""
    return matrix_to_quat(np.asarray(T, float)[:3, :3])


def object_box(task):
    """(centre (3,), size (3,)) in the object frame of a box that spans the grasp points."""
    pts = np.concatenate([np.zeros((1, 3)), np.stack([a.T_o_e[:3, 3] for a in task.arms])])
    lo, hi = pts.min(0), pts.max(0)
    size = np.maximum(hi - lo, 0.04)
    return 0.5 * (lo + hi), size


def interpolate_pose(poses, t: float) -> np.ndarray:
    """Pose at path parameter t in [0, K-1]: translation lerp, rotation slerp."""
    K = len(poses)
    k0 = int(np.clip(np.floor(t), 0, K - 1))
    k1 = min(k0 + 1, K - 1)
    s = float(np.clip(t - k0, 0.0, 1.0))
    if s == 0.0 or k0 == k1:
        return np.asarray(poses[k0], float)
    from jaxsoft.geometry_np import so3_exp, so3_log

    A, B = np.asarray(poses[k0], float), np.asarray(poses[k1], float)
    T = np.eye(4)
    T[:3, :3] = A[:3, :3] @ so3_exp(s * so3_log(A[:3, :3].T @ B[:3, :3]))
    T[:3, 3] = (1 - s) * A[:3, 3] + s * B[:3, 3]
    return T


class SceneView:
    """Owns the scene nodes of one loaded task."""

    def __init__(self, server):
        self.server = server
        self.scene = server.scene
        self.scene.set_up_direction("+z")
        self.arm_frames, self.parts, self.geometries = [], [], []
        self.base_gizmos, self.grasp_gizmos, self.path_gizmos = [], [], {}
        self.grasp_frames, self.targets, self.clouds, self.moves = [], [], {}, []
        self._nodes, self._path_nodes = [], []
        self.task = None
        self.object = None
        self._perturbed = None

    # ------------------------------------------------------------------ building

    def clear(self):
        self.set_perturbed(None)
        for h in self._path_nodes + self.targets + self.moves + list(self.clouds.values()) + self._nodes:
            if h is None:
                continue
            try:
                h.remove()
            except Exception:  # already gone with its parent
                pass
        self._nodes, self._path_nodes = [], []
        self.arm_frames, self.parts, self.geometries = [], [], []
        self.base_gizmos, self.grasp_gizmos, self.path_gizmos = [], [], {}
        self.grasp_frames, self.targets, self.clouds, self.moves = [], [], {}, []

    def _add(self, handle):
        self._nodes.append(handle)
        return handle

    def build(self, task, bases, geometries, q0):
        """Create every node of a task. bases (A, 4, 4) T_w_a; geometries: one
        :class:`app.visuals.ArmGeometry` per arm; q0: one configuration (n,) per arm."""
        self.clear()
        self.task, self.geometries = task, list(geometries)
        s = self.scene
        with self.server.atomic():
            for i, (arm, T, geo, q) in enumerate(zip(task.arms, bases, geometries, q0)):
                frame = self._add(s.add_frame(f"/arms/{i}", show_axes=True, axes_length=0.15, axes_radius=0.008,
                                              position=T[:3, 3], wxyz=wxyz(T)))
                self.arm_frames.append(frame)
                poses = geo.part_poses(q)
                handles = []
                for j, (part, P) in enumerate(zip(geo.parts, poses)):
                    handles.append(s.add_mesh_simple(f"/arms/{i}/parts/{j}", part.vertices, part.faces,
                                                     color=part.color, flat_shading=False, position=P[:3, 3],
                                                     wxyz=wxyz(P)))
                self.parts.append(handles)
                s.add_label(f"/arms/{i}/label", f"{arm.name} ({arm.robot})", position=(0.0, 0.0, 0.25))  # with its arm
                g = self._add(s.add_transform_controls(f"/gizmos/base{i}", scale=0.35, line_width=2.0,
                                                       position=T[:3, 3], wxyz=wxyz(T)))
                self.base_gizmos.append(g)
            for i, arm in enumerate(task.arms):
                self.grasp_frames.append(self._add(s.add_frame(f"/grasps/{i}", axes_length=0.12,
                                                               axes_radius=0.007)))
                self.grasp_gizmos.append(self._add(s.add_transform_controls(
                    f"/gizmos/grasp{i}", scale=0.18, line_width=1.5, visible=False)))
            ends = {"path": ("start", "end"), "grid": ("center",)}.get(task.poses_kind, ())
            for which in ends:
                T = self.path_anchor(which)
                self.path_gizmos[which] = self._add(s.add_transform_controls(
                    f"/gizmos/{which}", scale=0.25, line_width=1.5, position=T[:3, 3], wxyz=wxyz(T), visible=False))
            P = task.object_poses
            floor = min(float((bases[i] @ geometries[i].part_poses(q0[i]))[:, 2, 3].min())
                        for i in range(task.n_arms))
            floor = min(floor - 0.15, float(P[:, 2, 3].min()) - 0.2)
            c = np.concatenate([bases[:, :3, 3], P[:, :3, 3]]).mean(0)
            self._add(s.add_grid("/floor", width=6.0, height=6.0, cell_size=0.25, section_size=1.0,
                                 position=(float(c[0]), float(c[1]), floor)))
        self.rebuild_path()
        self.frame_camera(np.concatenate([bases[:, :3, 3], P[:, :3, 3]]))

    def frame_camera(self, points):
        """Point the camera (new clients' and the connected ones') at ``points`` (N, 3)."""
        c = points.mean(0)
        r = max(float(np.linalg.norm(points - c, axis=-1).max()), 0.8)
        eye = c + r * np.array([1.3, -1.6, 1.1])
        cam = self.server.initial_camera
        cam.look_at, cam.position = tuple(c), tuple(eye)
        for client in self.server.get_clients().values():
            client.camera.look_at, client.camera.position = tuple(c), tuple(eye)

    def rebuild_path(self):
        """(Re)draw what depends on the object poses and grasps: object, poses, path, targets."""
        task, s = self.task, self.scene
        for h in self._path_nodes + [t for t in self.targets if t is not None]:
            h.remove()
        self._path_nodes = []
        add = self._path_nodes.append
        with self.server.atomic():
            cen, size = object_box(task)
            self.object = s.add_frame("/object", show_axes=True, axes_length=0.1, axes_radius=0.006)
            add(self.object)
            s.add_box("/object/box", color=OBJECT_COLOR, dimensions=size, position=cen, opacity=0.85)  # goes with /object
            P = task.object_poses
            add(s.add_batched_axes("/path/poses", np.stack([wxyz(T) for T in P]), P[:, :3, 3],
                                   axes_length=0.05, axes_radius=0.004))
            if task.poses_kind != "grid" and len(P) > 1:
                seg = np.stack([P[:-1, :3, 3], P[1:, :3, 3]], 1)
                add(s.add_line_segments("/path/line", seg, (90, 90, 90), thickness=0.006))
            self.targets = [None] * task.n_arms
        self.set_targets(None)

    def path_anchor(self, which: str) -> np.ndarray:
        P = self.task.object_poses
        if which == "start":
            return P[0]
        if which == "end":
            return P[-1]
        c = np.asarray(P[0], float).copy()  # grid centre: the poses' mean position, their orientation
        c[:3, 3] = P[:, :3, 3].mean(0)
        return c

    # ------------------------------------------------------------------ updating

    def set_bases(self, bases, move_gizmos: bool = True):
        with self.server.atomic():
            for i, T in enumerate(bases):
                self.arm_frames[i].position, self.arm_frames[i].wxyz = T[:3, 3], wxyz(T)
                if move_gizmos:
                    self.base_gizmos[i].position, self.base_gizmos[i].wxyz = T[:3, 3], wxyz(T)

    def set_arm_q(self, i: int, q):
        poses = self.geometries[i].part_poses(q)
        with self.server.atomic():
            for h, P in zip(self.parts[i], poses):
                h.position, h.wxyz = P[:3, 3], wxyz(P)

    def set_object(self, t: float, move_gizmos: bool = True):
        """Object and grasp frames at path parameter t."""
        T = interpolate_pose(self.task.object_poses, t)
        with self.server.atomic():
            self.object.position, self.object.wxyz = T[:3, 3], wxyz(T)
            for i, arm in enumerate(self.task.arms):
                G = T @ arm.T_o_e
                self.grasp_frames[i].position, self.grasp_frames[i].wxyz = G[:3, 3], wxyz(G)
                if move_gizmos:
                    self.grasp_gizmos[i].position, self.grasp_gizmos[i].wxyz = G[:3, 3], wxyz(G)
        return T

    def set_path_gizmos(self):
        for which, g in self.path_gizmos.items():
            T = self.path_anchor(which)
            g.position, g.wxyz = T[:3, 3], wxyz(T)

    def set_targets(self, status):
        """Tip targets of every arm at every pose, coloured by ``status`` (K, A) or grey."""
        task = self.task
        with self.server.atomic():
            for i, arm in enumerate(task.arms):
                p = np.einsum("kij,j->ki", task.object_poses, arm.T_o_e[:, 3])[:, :3]
                if status is None:
                    colors = np.tile(np.array(UNKNOWN_COLOR, np.uint8), (len(p), 1))
                else:
                    colors = STATUS_COLORS[np.clip(np.asarray(status)[:, i], 0, len(STATUS_COLORS) - 1)]
                if self.targets[i] is not None:
                    self.targets[i].remove()
                self.targets[i] = (self.scene.add_point_cloud(
                    f"/path/targets{i}", p.astype(np.float32), colors, point_size=0.035, point_shape="circle"))

    def show_gizmos(self, kind: str, visible: bool):
        group = {"bases": self.base_gizmos, "grasps": self.grasp_gizmos, "path": list(self.path_gizmos.values())}
        for g in group[kind]:
            g.visible = visible

    def set_cloud(self, i: int, points, colors, point_size: float):
        """Arm i's workspace point cloud (base frame), or none (points None)."""
        old = self.clouds.pop(i, None)
        if old is not None:
            old.remove()
        if points is not None and len(points):
            self.clouds[i] = self.scene.add_point_cloud(f"/arms/{i}/table", np.asarray(points, np.float32),
                                                        colors, point_size=point_size, point_shape="square")

    def set_perturbed(self, bases):
        """Frames at the perturbed bases (N, A, 4, 4) of a perturbation study; None clears."""
        old = getattr(self, "_perturbed", None)
        if old is not None:
            old.remove()
        self._perturbed = None
        if bases is None:
            return
        B = np.asarray(bases, float).reshape(-1, 4, 4)
        self._perturbed = self.scene.add_batched_axes("/perturbed", np.stack([wxyz(T) for T in B]), B[:, :3, 3],
                                                      axes_length=0.08, axes_radius=0.004)

    def set_moves(self, moves):
        """IK check moves: list of (arm index, T_from, T_to, text) drawn as an arrow line
        from the GA's base to the final base with a label; [] clears them."""
        for h in self.moves:
            h.remove()
        self.moves = []
        for i, A, B, text in moves:
            seg = np.stack([A[:3, 3], B[:3, 3]])[None]
            self.moves.append(self.scene.add_line_segments(f"/moves/{i}/line", seg, (230, 60, 160), thickness=0.015))
            self.moves.append(self.scene.add_frame(f"/moves/{i}/ga", axes_length=0.1, axes_radius=0.005,
                                                   position=A[:3, 3], wxyz=wxyz(A)))
            self.moves.append(self.scene.add_label(f"/moves/{i}/label", text, position=0.5 * (A[:3, 3] + B[:3, 3])))


def gizmo_pose(handle) -> np.ndarray:
    """T (4, 4) of a transform control's current pose."""
    from jaxsoft.geometry_np import make_transform, quat_to_matrix

    return make_transform(quat_to_matrix(np.asarray(handle.wxyz, float)), np.asarray(handle.position, float))


__all__ = ["SceneView", "STATUS_COLORS", "gizmo_pose", "interpolate_pose", "object_box", "wxyz"]
