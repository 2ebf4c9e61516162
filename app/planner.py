"""The planner: a viser server with the GUI panel and the scene, wired to a
:class:`~app.session.PlannerSession`.

Threads: viser runs GUI callbacks in its thread pool; long work (optimising, planning
joint paths, the perturbation study, loading a workspace table) runs in one worker thread
(:class:`~app.jobs.JobRunner`) and reports back through the GUI handles, so the page never
waits on it. The play button runs a small timer thread that moves the time slider.

With ``state_file``, the planner writes what it shows (task, message, progress, score,
joint state, ...) as JSON after every change: scripts and the browser tests read it.
"""

from __future__ import annotations

import copy
import logging
import math
import threading
import time
from pathlib import Path

import numpy as np

from app.jobs import JobRunner
from app.readouts import errors_text, ik_moves, perturbation_text, progress_text, result_text
from app.scene import SceneView, gizmo_pose
from app.session import PlannerSession, shipped_configs
from app.visuals import arm_geometry
from jaxsoft.errors import JaxsoftError
from jaxsoft.files import plain_data, write_json_atomic

log = logging.getLogger(__name__)

_EMPTY_PLOT = (np.array([0.0, 1.0]), np.array([np.nan, np.nan]), np.array([np.nan, np.nan]))
VAR_LABELS = ("x [m]", "y [m]", "z [m]", "a [deg]", "b [deg]", "c [deg]")
PLAY_RATE_HZ = 10.0
PROGRESS_MIN_INTERVAL_S = 0.1  # GUI updates from the GA at most this often
TABLE_POINT_SIZE = 0.04


class Planner:
    """One planner server. ``Planner(config).serve_forever()`` is ``jaxsoft planner``."""

    def __init__(self, config=None, *, host: str = "127.0.0.1", port: int = 8080, state_file=None,
                 cache_dir=None):
        import viser

        self.session = PlannerSession(config)  # a bad config fails here, before anything listens
        self.cache_dir = cache_dir
        self.state_file = Path(state_file) if state_file else None
        self._ui = threading.RLock()  # one GUI change at a time (callbacks run in a thread pool)
        self._state = {"message": "", "message_kind": "info", "busy": None, "progress": None, "score": None,
                       "t": 0.0, "q": {}, "saved": {}, "optimize": None}
        self._last_progress = 0.0
        self._history = ([], [], [])  # generation, best, mean (live convergence plot)
        self._clouds = {}  # table key -> WorkspaceCloud
        self._playing = threading.Event()
        self.jobs = JobRunner(self._job_done)
        self.server = viser.ViserServer(host=host, port=port, label="jaxsoft planner", verbose=False)
        self.host, self.port = host, self.server.get_port()
        self.server.gui.configure_theme(control_width="medium", dark_mode=False,
                                        show_share_button=False)  # no public share tunnel: loopback only
        self.server.gui.main_panel.dock_right()
        self.view = SceneView(self.server)
        self._clients = set()
        self.server.on_client_connect(lambda client: self._client_seen(client.client_id, True))
        self.server.on_client_disconnect(lambda client: self._client_seen(client.client_id, False))
        self._arm_gui = []
        self._build_panel()
        try:
            if self.session.task is not None:
                self._show_loaded()
            else:
                self._write_state()
        except BaseException:
            self.server.stop()
            raise

    def _client_seen(self, client_id, connected: bool):
        (self._clients.add if connected else self._clients.discard)(client_id)
        self._state["clients"] = len(self._clients)
        self._write_state()

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    # ================================================================== panel

    def _build_panel(self):
        """The panel, top to bottom: what a user does most first."""
        gui = self.server.gui
        self.md_title = gui.add_markdown("**jaxsoft planner**")
        self.md_message = gui.add_markdown("")
        self._panel_task(gui)
        self._panel_optimize(gui)
        self._panel_play(gui)
        self._panel_settings(gui)
        self.folder_bases = gui.add_folder("Bases (free variables and bounds)")  # filled per task
        self._panel_gizmos(gui)
        self._panel_table(gui)
        self._panel_save(gui)

    def _panel_task(self, gui):
        with gui.add_folder("Task"):
            names = list(shipped_configs()) or ["(none)"]
            self.dd_config = gui.add_dropdown("Shipped config", names, initial_value=names[0])
            self.btn_load_shipped = gui.add_button("Load shipped config")
            self.txt_config = gui.add_text("Config file", "")
            self.btn_load_file = gui.add_button("Load config file")
            self.md_task = gui.add_markdown("")
        self.btn_load_shipped.on_click(lambda ev: self._guard(lambda: self.load(self.dd_config.value)))
        self.btn_load_file.on_click(lambda ev: self._guard(lambda: self.load(self.txt_config.value.strip())))

    def _panel_optimize(self, gui):
        from viser import uplot

        from app.scene import STATUS_LEGEND

        with gui.add_folder("Optimize"):
            self.cb_ik = gui.add_checkbox("IK check", True, hint="plan every arm's joint path after the GA "
                                          "and move bases that cannot follow it (as jaxsoft place)")
            self.btn_opt = gui.add_button("Optimize", color="green")
            self.btn_cancel = gui.add_button("Cancel", color="red", disabled=True)
            self.md_progress = gui.add_markdown("")
            self.plot = gui.add_uplot(
                data=_EMPTY_PLOT,
                series=(uplot.Series(label="generation"), uplot.Series(label="best", stroke="#1a9850", width=2),
                        uplot.Series(label="mean", stroke="#4575b4", width=1.5)),
                scales={"x": uplot.Scale(time=False, auto=True), "y": uplot.Scale(auto=True)},
                title="Convergence", aspect=1.8)
            self.md_result = gui.add_markdown("")
            gui.add_markdown(f"_{STATUS_LEGEND}_")
        self.btn_opt.on_click(lambda ev: self._guard(self.start_optimize))
        self.btn_cancel.on_click(lambda ev: self.jobs.cancel())

    def _panel_play(self, gui):
        with gui.add_folder("Play"):
            self.sl_time = gui.add_slider("Pose", 0.0, 1.0, 0.05, 0.0)
            self.btn_play = gui.add_button("Play")
            self.num_speed = gui.add_number("Speed [poses/s]", 2.0, min=0.1, max=50.0, step=0.1)
            self.btn_plan = gui.add_button("Plan joint paths")
            self.md_errors = gui.add_markdown("")
            self.num_perturb = gui.add_number("Perturbed designs", 10, min=1, max=500, step=1)
            self.btn_perturb = gui.add_button("Perturbation study")
            self.md_perturb = gui.add_markdown("")
        self.sl_time.on_update(lambda ev: self._set_time(self.sl_time.value))
        self.btn_play.on_click(lambda ev: self._toggle_play())
        self.btn_plan.on_click(lambda ev: self._guard(self.start_plan))
        self.btn_perturb.on_click(lambda ev: self._guard(self.start_perturbation))

    def _panel_settings(self, gui):
        with gui.add_folder("Object and optimizer"):
            self.num_mass = gui.add_number("Mass [kg]", 0.0, step=0.01)
            self.num_pop = gui.add_number("Population", 100, step=1)
            self.num_gen = gui.add_number("Generations", 10, step=1)
            self.num_pm = gui.add_number("Perturbation [m]", 0.1, step=0.01)
            self.num_pdeg = gui.add_number("Perturbation [deg]", 10.0, step=0.5)
            self.num_seed = gui.add_number("Seed", 0, step=1)
        self._on_edit(self.num_mass, lambda v: self.session.set_mass(v))
        self._on_edit(self.num_pop, lambda v: self.session.set_setting("population", _int(v, "population")))
        self._on_edit(self.num_gen, lambda v: self.session.set_setting("generations", _int(v, "generations")))
        self._on_edit(self.num_pm, lambda v: self.session.set_setting("perturb_m", float(v)))
        self._on_edit(self.num_pdeg, lambda v: self.session.set_setting("perturb_deg", float(v)))
        self._on_edit(self.num_seed, lambda v: self.session.set_setting("seed", _int(v, "seed")))

    def _panel_gizmos(self, gui):
        with gui.add_folder("Gizmos", expand_by_default=False):
            self.cb_giz_bases = gui.add_checkbox("Move bases", True)
            self.cb_giz_grasps = gui.add_checkbox("Move grasps", False)
            self.cb_giz_path = gui.add_checkbox("Move path ends", False)
        for cb, kind in ((self.cb_giz_bases, "bases"), (self.cb_giz_grasps, "grasps"), (self.cb_giz_path, "path")):
            cb.on_update(lambda ev, cb=cb, kind=kind: self.view.show_gizmos(kind, cb.value) if self.view.task else None)

    def _panel_table(self, gui):
        with gui.add_folder("Workspace table", expand_by_default=False):
            self.dd_table_arm = gui.add_dropdown("Table of arm", ["-"])
            self.cb_table = gui.add_checkbox("Show table", False)
            self.sl_payload = gui.add_slider("Payload [kg]", 0.0, 5.0, 0.05, 0.0)
            self.num_points = gui.add_number("Max points", 20000, min=100, max=200000, step=1000)
            self.md_table = gui.add_markdown("")
        self.cb_table.on_update(lambda ev: self._guard(self._update_table))
        for h in (self.dd_table_arm, self.sl_payload, self.num_points):
            h.on_update(lambda ev: self._guard(self._update_table) if self.cb_table.value else None)

    def _panel_save(self, gui):
        with gui.add_folder("Save"):
            self.txt_save_config = gui.add_text("Config to", "")
            self.btn_save_config = gui.add_button("Save config")
            self.txt_save_result = gui.add_text("Result folder", "")
            self.btn_save_result = gui.add_button("Save result")
        self.btn_save_config.on_click(lambda ev: self._guard(lambda: self.save_config(self.txt_save_config.value)))
        self.btn_save_result.on_click(lambda ev: self._guard(lambda: self.save_result(self.txt_save_result.value)))

    def _on_edit(self, handle, apply):
        """Run ``apply(value)`` when the user changes ``handle``; a bad value shows the
        library's message and the field goes back to the task's value."""
        def cb(ev):
            if ev.client is None:  # our own sync of the field
                return
            self._edit(lambda: apply(handle.value))

        handle.on_update(cb)

    def _guard(self, fn):
        """Run a GUI action; a user error becomes the message (nothing else changes)."""
        with self._ui:
            try:
                fn()
            except JaxsoftError as exc:
                self._message(str(exc), "error")

    def _edit(self, fn):
        with self._ui:
            try:
                if self.jobs.busy == "optimize":
                    raise JaxsoftError("the task cannot change while it is being optimized: cancel first")
                fn()
            except JaxsoftError as exc:
                self._message(str(exc), "error")
                self._sync_fields()
                self._sync_scene()
                return False
            self._message("", "info")
            self._reset_result_views()  # an edit drops the result, its paths and studies
            self._after_task_change()
            return True

    # ================================================================= loading

    def load(self, name_or_path) -> None:
        """Load a task config (a file or a shipped config's name) and draw it."""
        if not str(name_or_path).strip():
            raise JaxsoftError("give a config file (or pick a shipped config)")
        if self.jobs.busy:
            raise JaxsoftError(f"busy ({self.jobs.busy}): wait or cancel first")
        self._stop_play()
        with self._ui:
            self.session.load(name_or_path)
            self._show_loaded()

    def _show_loaded(self):
        """Draw the task just loaded into the session and set up its controls."""
        with self._ui:
            task = self.session.task
            self._geometries = [arm_geometry(a.load_robot()) for a in task.arms]
            self._q_rest = [0.5 * np.add(*g.robot.sampling_limits()) for g in self._geometries]  # 0 for a continuous joint
            self.view.build(task, self.session.bases(), self._geometries, self._q_rest)
            self._build_arm_gui()
            self.dd_table_arm.options = [a.name for a in task.arms]
            self.dd_table_arm.value = task.arms[0].name
            self.cb_table.value = False
            self._clouds.clear()
            for kind, cb in (("bases", self.cb_giz_bases), ("grasps", self.cb_giz_grasps), ("path", self.cb_giz_path)):
                self.view.show_gizmos(kind, cb.value)
            stem = self.session.path.stem
            if stem in self.dd_config.options and shipped_configs().get(stem) == self.session.path:
                self.dd_config.value = stem
            self.txt_config.value = str(self.session.path)
            self.txt_save_config.value = str(Path("runs") / f"{stem}_edited.toml")
            self.txt_save_result.value = str(Path("runs") / f"{stem}_planner")
            self._reset_result_views()
            self._message(f"loaded {self.session.path}", "info")
            self._after_task_change()

    def _build_arm_gui(self):
        for h in self._arm_gui:
            h.remove()
        self._arm_gui = []
        gui = self.server.gui
        self._var_gui = []
        with self.folder_bases:
            for i, arm in enumerate(self.session.task.arms):
                folder = gui.add_folder(f"{arm.name} ({arm.robot})", expand_by_default=i == 0)
                self._arm_gui.append(folder)
                rows = []
                with folder:
                    for j, label in enumerate(VAR_LABELS):
                        free = gui.add_checkbox(f"{arm.name}: {label.split()[0]} free", False)
                        bounds = gui.add_vector2(f"{arm.name}: {label}", (0.0, 0.0), step=0.01 if j < 3 else 0.5)
                        free.on_update(lambda ev, i=i, j=j: self._var_changed(ev, i, j, toggled=True))
                        bounds.on_update(lambda ev, i=i, j=j: self._var_changed(ev, i, j, toggled=False))
                        rows.append((free, bounds))
                self._var_gui.append(rows)
        for i, g in enumerate(self.view.base_gizmos):
            g.on_update(lambda ev, i=i: self._base_dragged(ev, i))
        for i, g in enumerate(self.view.grasp_gizmos):
            g.on_update(lambda ev, i=i: self._grasp_dragged(ev, i))
        for which, g in self.view.path_gizmos.items():
            g.on_update(lambda ev, which=which: self._path_dragged(ev, which))

    def _var_changed(self, ev, i, j, toggled):
        if ev.client is None:
            return
        free, bounds = self._var_gui[i][j]
        var = self.session.task.arms[i].base[j]
        to_user = math.degrees if j >= 3 else float
        lo, hi = (float(x) for x in bounds.value)
        if toggled:
            if free.value:  # newly free: around the fixed value, unless the fields already say where
                if lo == hi:
                    w = 0.5 if j < 3 else 45.0
                    lo, hi = lo - w, hi + w
            else:
                lo = hi = to_user(self.session.design[i, j])
        elif not free.value:
            # A fixed variable shows (value, value): whichever field changed is the value.
            old = to_user(var.value)
            lo = hi = hi if abs(lo - old) < 1e-12 else lo
        self._edit(lambda: self.session.set_base_variable(i, j, free.value, lo, hi))

    def _base_dragged(self, ev, i):
        if ev.phase == "update":
            # Preview: the arm follows the gizmo; the task changes when it is released.
            self.view.arm_frames[i].position, self.view.arm_frames[i].wxyz = ev.target.position, ev.target.wxyz
            return
        if ev.phase == "end":
            self._edit(lambda: self.session.move_base(i, gizmo_pose(ev.target)))

    def _grasp_dragged(self, ev, i):
        if ev.phase != "end":
            return
        from jaxsoft.geometry_np import se3_inverse

        T_w_o = self.view.set_object(self._state["t"], move_gizmos=False)
        self._edit(lambda: self.session.set_grasp(i, se3_inverse(T_w_o) @ gizmo_pose(ev.target)))

    def _path_dragged(self, ev, which):
        if ev.phase == "end":
            self._edit(lambda: self.session.set_path_end(which, gizmo_pose(ev.target)))

    # ============================================================ sync helpers

    def _after_task_change(self):
        """The task, design or result changed: sync fields, scene and read-outs."""
        self._sync_fields()
        self._sync_scene()
        self._show_task()
        self._write_state()

    def _sync_fields(self):
        s = self.session
        task = s.task
        if task is None:
            return
        st = task.settings
        for h, v in ((self.num_mass, task.object_mass_kg), (self.num_pop, st.population),
                     (self.num_gen, st.generations), (self.num_pm, st.perturb_m), (self.num_pdeg, st.perturb_deg),
                     (self.num_seed, st.seed)):
            h.value = v
        for i, arm in enumerate(task.arms):
            for j, var in enumerate(arm.base):
                free, bounds = self._var_gui[i][j]
                f = math.degrees if j >= 3 else float
                free.value = var.free
                bounds.value = (round(f(var.lower), 9), round(f(var.upper), 9))
        K = task.n_poses
        self.sl_time.max = max(K - 1, 1)
        self.sl_time.step = 0.05 if K > 1 else 1
        if self._state["t"] > K - 1:
            self._state["t"] = 0.0
            self.sl_time.value = 0.0

    def _sync_scene(self):
        s = self.session
        if s.task is None:
            return
        if self.view.task is not s.task:
            self.view.task = s.task
            self.view.rebuild_path()
            self.view.set_path_gizmos()
        self.view.set_bases(s.bases())
        status = None if s.result is None else s.result.status
        self.view.set_targets(status)
        self._set_time(self._state["t"])

    def _show_task(self):
        t = self.session.task
        if t is None:
            return
        arms = ", ".join(f"{a.name} ({a.robot})" for a in t.arms)
        self.md_task.content = (f"**{t.name}**: {t.n_arms} arms ({arms}), {t.n_poses} object poses "
                                f"({t.poses_kind}), {t.n_free} free base variables")

    def _message(self, text: str, kind: str = "info"):
        self._state["message"], self._state["message_kind"] = text, kind
        self.md_message.content = f"**Error:** {text}" if kind == "error" and text else (f"_{text}_" if text else "")
        self._write_state()

    # ============================================================ optimizing

    def start_optimize(self):
        self._require_task()
        ik = bool(self.cb_ik.value)
        self._history = ([], [], [])
        self._state["live"] = []
        self._reset_result_views()
        self._state["optimize"] = {"started": time.time(), "ik_check": ik}
        self._start_job("optimize", lambda cancel: self._optimize_job(cancel, ik))

    def _optimize_job(self, cancel, ik_check):
        t0 = time.perf_counter()
        result = self.session.optimize(progress=self._progress, cancel=cancel, ik_check=ik_check,
                                       cache_dir=self.cache_dir)
        t1 = time.perf_counter()
        if result is None:
            return None
        self._state["optimize"] |= {"wall_s": t1 - t0}
        with self._ui:
            self._show_result()
            self._after_task_change()
        # The joint paths of the result, for Play (same planner and key as jaxsoft verify).
        if cancel.is_set():
            return result
        self._progress_text("planning the joint paths of the result ...")
        self.session.plan_paths(progress=self._progress)
        self._state["optimize"] |= {"paths_s": time.perf_counter() - t1}
        return result

    def _progress(self, ev):
        """A :class:`jaxsoft.progress.Progress` event from the worker thread."""
        self._state["progress"] = {"stage": ev.stage, "done": ev.done, "total": ev.total, "best": ev.best,
                                   "mean": ev.mean, "message": ev.message}
        if ev.stage == "optimize" and ev.best is not None:
            g, b, m = self._history
            if not g or ev.done > g[-1]:
                g.append(ev.done), b.append(ev.best), m.append(ev.mean)
                self._state["live"] = [[x, y, z, ev.total] for x, y, z in zip(g, b, m)]  # what the plot showed
        now = time.perf_counter()
        if now - self._last_progress < PROGRESS_MIN_INTERVAL_S and not ev.finished:
            return
        self._last_progress = now
        self._show_progress(ev)
        self._write_state()

    def _show_progress(self, ev):
        self.md_progress.content = progress_text(ev)
        g, b, m = self._history
        if ev.stage == "optimize" and g:
            x = np.asarray(g if len(g) > 1 else [0.0] + g, float)  # uPlot needs two points
            self.plot.data = (x, np.asarray(b if len(g) > 1 else b * 2, float),
                              np.asarray(m if len(g) > 1 else m * 2, float))

    def _progress_text(self, text):
        self.md_progress.content = text
        self._state["progress"] = {"stage": "paths", "message": text}
        self._write_state()

    def _show_result(self):
        r = self.session.result
        if r is None:
            return
        self._state["score"] = float(r.score)
        self.plot.data = (np.arange(1, len(r.max_history) + 1, dtype=float), np.asarray(r.max_history, float),
                          np.asarray(r.mean_history, float))
        self.md_result.content = result_text(r)
        self.view.set_moves(ik_moves(r))

    def _reset_result_views(self):
        self._state["score"] = None
        self.md_result.content = ""
        self.md_progress.content = ""
        self.md_errors.content = ""
        self.md_perturb.content = ""
        self.view.set_moves([])
        self.view.set_perturbed(None)
        self.plot.data = _EMPTY_PLOT

    def _require_task(self) -> None:
        """Refuse an action that needs a task while none is loaded."""
        if self.session.task is None:
            raise JaxsoftError("load a task first")

    def _start_job(self, name: str, job) -> None:
        """Run ``job(cancel)`` in the background as ``name`` (the buttons show it busy), or
        refuse while another job runs."""
        if not self.jobs.start(name, job):
            raise JaxsoftError(f"busy ({self.jobs.busy}): wait or cancel first")
        self._set_busy(name)

    def _set_busy(self, name):
        self._state["busy"] = name
        self.btn_opt.disabled = name is not None
        self.btn_cancel.disabled = name is None
        self.btn_plan.disabled = self.btn_perturb.disabled = name is not None
        self._write_state()

    def _job_done(self, name, value, error):
        with self._ui:
            if error == "cancelled":
                self._message(f"{name} cancelled; the task is unchanged", "info")
                self.md_progress.content = "cancelled"
            elif error:
                self._message(f"{name}: {error}" if not error.startswith(name) else error, "error")
            else:
                self._message(f"{name} finished", "info")
            if name == "optimize" and not error:
                self.md_progress.content = "done"
            self._sync_scene()  # the arms at their planned joints, before the state says "not busy"
            self._show_errors()
            self._set_busy(None)

    # ============================================================ joint paths

    def start_plan(self):
        self._require_task()
        self._start_job("plan", lambda cancel: self.session.plan_paths(progress=self._progress))
        self._progress_text("planning joint paths ...")

    def start_perturbation(self):
        self._require_task()
        n = _int(self.num_perturb.value, "perturbed designs")
        if n < 1:
            raise JaxsoftError(f"perturbed designs: must be >= 1, got {n}")

        def job(cancel):
            study = self.session.perturbation_study(n, progress=self._progress)
            with self._ui:
                self._show_perturbation(study)
            return study

        self._start_job("perturbation study", job)
        self._progress_text(f"planning from {n} perturbed designs ...")

    def _show_perturbation(self, rep):
        if rep is None or rep.perturbation is None:
            return
        d = rep.to_dict()["perturb"]
        self.md_perturb.content = perturbation_text(d)
        self.view.set_perturbed(rep.perturbation.bases)
        self._state["perturbation"] = d["all_arms"] | {"n": d["n"]}

    # ============================================================ time / play

    def _set_time(self, t):
        with self._ui:
            s = self.session
            if s.task is None or self.view.task is None:
                return
            t = float(np.clip(t, 0.0, s.task.n_poses - 1))
            self._state["t"] = t
            self.view.set_object(t)
            qs = s.joint_state(t)
            for i, arm in enumerate(s.task.arms):
                self.view.set_arm_q(i, qs.get(arm.name, self._q_rest[i]))
            self._state["q"] = {k: [float(x) for x in v] for k, v in qs.items()}
            self._show_errors()
            self._write_state()

    def _show_errors(self):
        s = self.session
        if not s.tracks:
            self.md_errors.content = "_no joint paths yet: Optimize, or Plan joint paths for the design shown_"
            return
        self.md_errors.content = errors_text(s.tracks, int(round(self._state["t"])), s.task.n_poses)

    def _toggle_play(self):
        if self._playing.is_set():
            self._stop_play()
            return
        if not self.session.tracks:
            self._message("no joint paths to play yet: Optimize, or Plan joint paths", "error")
            return
        self._playing.set()
        self.btn_play.label = "Pause"
        threading.Thread(target=self._play_loop, daemon=True, name="planner-play").start()

    def _stop_play(self):
        self._playing.clear()
        self.btn_play.label = "Play"

    def _play_loop(self):
        dt = 1.0 / PLAY_RATE_HZ
        while self._playing.is_set():
            with self._ui:  # checked and applied together: no step after Pause or a new task
                if not self._playing.is_set() or self.session.task is None:
                    break
                t = self._state["t"] + float(self.num_speed.value) * dt
                if t > self.session.task.n_poses - 1 + 1e-9:
                    t = 0.0
                self.sl_time.value = round(t, 3)  # its callback moves the arms
            time.sleep(dt)

    # ============================================================ table cloud

    def _update_table(self):
        s = self.session
        if s.task is None:
            return
        names = [a.name for a in s.task.arms]
        i = names.index(self.dd_table_arm.value) if self.dd_table_arm.value in names else 0
        for j in list(self.view.clouds):
            if j != i or not self.cb_table.value:
                self.view.set_cloud(j, None, None, 0)
        if not self.cb_table.value:
            self._state["table"] = None
            self.md_table.content = ""
            self._write_state()
            return
        key = s.table_key(i)
        cloud = self._clouds.get(key)
        if cloud is None:
            def job(cancel):
                c = s.workspace_cloud(i, cache_dir=self.cache_dir, progress=self._progress, cancel=cancel)
                self._clouds[key] = c
                with self._ui:
                    self._update_table()
                return c

            self._start_job("workspace table", job)
            self.md_table.content = "loading the table ..."
            return
        from app.workspace import GRAVITY, viridis

        self.sl_payload.max = max(round(cloud.max_payload_n / GRAVITY, 2), 0.05)
        pts, w = cloud.points(self.sl_payload.value, int(self.num_points.value))
        self.view.set_cloud(i, pts, viridis(w), TABLE_POINT_SIZE)
        self.md_table.content = (f"{len(pts)} of {len(cloud.centers)} reached position bins of "
                                 f"{names[i]} hold {self.sl_payload.value:.2f} kg (colour: scaled "
                                 "manipulability, viridis; dark = low)")
        self._state["table"] = {"arm": names[i], "points": int(len(pts)), "payload_kg": float(self.sl_payload.value)}
        self._write_state()

    # ================================================================= saving

    def save_config(self, path) -> Path:
        out = self._save("config", path, "give a file to save the config to", self.session.save_config)
        self._message(f"saved the task to {out} (jaxsoft place {out})", "info")
        return out

    def save_result(self, out_dir) -> Path:
        out = self._save("result", out_dir, "give a folder to save the result in", self.session.save_result)
        self._message(f"saved {out} (jaxsoft verify {Path(out).parent})", "info")
        return out

    def _save(self, what: str, where, missing: str, save) -> Path:
        """``save(where)`` (the text field's value, stripped; ``missing`` says what to give when
        it is empty), recorded in the state as saved ``what``."""
        where = str(where).strip()
        if not where:
            raise JaxsoftError(missing)
        out = save(where)
        self._state["saved"][what] = str(out)
        return out

    # ================================================================== state

    def state(self) -> dict:
        """What the planner shows, as plain data (also written to ``state_file``)."""
        s = self.session
        with self._ui:  # a consistent snapshot (t with its q)
            out = copy.deepcopy(self._state)
        out |= {"url": self.url, "port": self.port}
        if s.task is not None:
            out |= {"task": s.task.name, "config": plain_data(s.config), "n_poses": s.task.n_poses,
                    "design": s.design.tolist(), "has_paths": bool(s.tracks),
                    "has_result": s.result is not None}
        return out

    def _write_state(self):
        if self.state_file is None:
            return
        try:
            write_json_atomic(self.state(), self.state_file)
        except OSError as exc:
            log.warning("planner: cannot write the state file %s: %s", self.state_file, exc)

    # ================================================================== serve

    def serve_forever(self):
        try:
            while True:
                time.sleep(3600)
        finally:
            self.close()

    def close(self):
        self._stop_play()
        self.jobs.cancel()
        self.server.stop()


def _int(v, what) -> int:
    if isinstance(v, float) and not v.is_integer():
        raise JaxsoftError(f"{what}: expected a whole number, got {v:g}")
    return int(v)




def serve(config=None, *, host: str = "127.0.0.1", port: int = 8080, state_file=None, cache_dir=None,
          announce=print) -> Planner:
    """Start a planner (``jaxsoft planner``) and announce its URL; returns it running."""
    planner = Planner(config, host=host, port=port, state_file=state_file, cache_dir=cache_dir)
    if announce is not None:
        announce(f"jaxsoft planner: serving on {planner.url} (Ctrl+C to stop)")
    return planner


__all__ = ["Planner", "serve"]
