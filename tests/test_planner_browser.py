"""The planner in a real browser: Playwright driving Debian's Chromium headless.

One planner process (``jaxsoft planner CONFIG --port 0 --state-file F``) serves a small
Kaa + Baxter task with coarse tables (built in seconds from an empty cache) for the whole
module; the tests run in file order against it. The planner writes what it shows to the
state file, which the tests poll (GUI callbacks run in a thread pool: never assert at
once). Flags, selectors and pitfalls: shared/docs/browser-tests.md.

Artifacts: screenshots in ``$JAXSOFT_ARTIFACTS`` (default ``runs/test-artifacts/``), the last
one, after optimising and moving the time slider, as ``planner.png``.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from processes import interrupt
from task_toml import arm, folder_with, kaa_arm, path_task

CHROMIUM = "/usr/bin/chromium"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--enable-unsafe-swiftshader"]
ROOT = Path(__file__).resolve().parents[1]
# Software WebGL draws every frame on the CPU: a small page while testing, a larger one for
# the artifact that the README shows.
SMALL_VIEW, ARTIFACT_VIEW = {"width": 1000, "height": 640}, {"width": 1280, "height": 800}
ARTIFACTS = Path(os.environ.get("JAXSOFT_ARTIFACTS", ROOT / "runs" / "test-artifacts"))  # runs/ is git-ignored

try:
    from playwright.sync_api import sync_playwright
except ImportError:  # pragma: no cover - depends on the environment
    sync_playwright = None

pytestmark = [
    pytest.mark.skipif(sync_playwright is None, reason="playwright is not installed (pip install playwright)"),
    pytest.mark.skipif(not os.access(CHROMIUM, os.X_OK),
                       reason=f"no Chromium at {CHROMIUM} (apt-get install chromium)"),
]

SMALL_TASK = path_task(
    "planner_small", 0.5, 5, "{ xyz = [0.0, 0.0, -0.1], euler_xzx_deg = [0.0, 0.0, 0.0] }",
    "{ xyz = [0.3, 0.0, 0.2], euler_xzx_deg = [0.0, 0.0, 0.0] }", seed=3, population=64, generations=24,
    description="Kaa + Baxter, a short path, coarse tables (the planner's browser tests)",
) + kaa_arm(limits="sim", table={"d_rot_deg": "60.0", "dq_deg": "30.0"}) + arm(
    "baxter", "baxter_left", "{ xyz = [0.0, 0.25, 0.0], euler_xzx_deg = [180.0, 0.0, 0.0] }",
    {"x": "[-1.5, 1.5]", "y": "[0.0, 1.5]", "z": "0.0", "b_deg": "[-180.0, 180.0]"},
    table={"d_rot_deg": "60.0", "sampling": '"product"', "n_samples": "50000"})


class Planner:
    """The planner process and its state file."""

    def __init__(self, proc, state_file: Path, log_file: Path):
        self.proc, self.state_file, self.log_file = proc, state_file, log_file

    def state(self) -> dict:
        try:
            return json.loads(self.state_file.read_text())
        except (FileNotFoundError, json.JSONDecodeError):
            return {}

    def wait(self, pred, timeout: float, what: str) -> dict:
        """Poll the state until ``pred(state)`` holds; fail with the last state otherwise."""
        t_end = time.monotonic() + timeout
        st = {}
        while time.monotonic() < t_end:
            if self.proc.poll() is not None:
                pytest.fail(f"the planner exited ({self.proc.returncode}) while waiting for {what}:\n{self.log()}")
            st = self.state()
            try:
                if st and pred(st):
                    return st
            except (KeyError, TypeError, IndexError):
                pass
            time.sleep(0.1)
        st.pop("config", None)
        pytest.fail(f"timed out after {timeout:.0f} s waiting for {what}; last state {st}\n{self.log()}")

    def log(self) -> str:
        return self.log_file.read_text()[-3000:] if self.log_file.exists() else ""


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    return folder_with(tmp_path_factory, "planner", "small.toml", SMALL_TASK)


@pytest.fixture(scope="module")
def env(workdir):
    e = dict(os.environ)
    # One compilation cache for the planner and the command line run against it: the
    # command line loads the GA program the planner compiled (same task, same shapes).
    e.update(JAX_PLATFORMS="cpu", JAXSOFT_CACHE=str(workdir / "tables"), JAXSOFT_COMPILE_CACHE=str(workdir / "xla"),
             PYTHONUNBUFFERED="1")
    return e


@pytest.fixture(scope="module")
def planner(workdir, env):
    state_file, log_file = workdir / "state.json", workdir / "planner.log"
    t0 = time.perf_counter()
    with open(log_file, "w") as log:
        proc = subprocess.Popen([sys.executable, "-m", "jaxsoft.cli.main", "planner", str(workdir / "small.toml"),
                                 "--port", "0", "--state-file", str(state_file)],
                                cwd=workdir, env=env, stdout=log, stderr=subprocess.STDOUT)
    p = Planner(proc, state_file, log_file)
    try:
        st = p.wait(lambda s: s.get("task") == "planner_small", 90, "the planner to load the task")
        p.startup_s = time.perf_counter() - t0
        p.url = st["url"]
        yield p
    finally:
        interrupt(proc, 10)


@pytest.fixture(scope="module")
def page(planner):
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        pg = browser.new_page(viewport=SMALL_VIEW)
        pg.set_default_timeout(30000)
        t0 = time.perf_counter()
        pg.goto(planner.url)
        # Connected: the planner saw the client and the page shows the panel's task line.
        planner.wait(lambda s: s.get("clients", 0) >= 1, 90, "the browser to connect")
        pg.get_by_text("planner_small", exact=False).first.wait_for(timeout=90000)
        pg.connect_s = time.perf_counter() - t0
        pg.scene_style = pg.add_style_tag(content=HIDE_SCENE)
        yield pg
        browser.close()


def row(page, label):
    """The input row of a viser control, found from its label (browser-tests.md)."""
    return page.get_by_text(label, exact=True).locator("xpath=ancestor::p/parent::div/following-sibling::div")


def fill(page, label, value, index=0):
    box = row(page, label).locator("input").nth(index)
    box.fill(str(value))
    box.press("Enter")


# Headless Chromium draws WebGL in software: its GPU process keeps 1.8 of the 2 cores busy
# (about 3 frames per second), and the page stalls in GL calls. With the other test worker and
# the planner's compiles on the machine, one slider move took 4-27 s in the browser before the
# planner saw it (the planner itself answered in 0.03-0.1 s; in one CI run the GUI seemed
# blocked for the whole optimisation). So the 3D view's container is out of the layout while
# the tests drive the panel (three.js then draws at size 0: 0.15 cores), and is shown for the
# screenshots. (Holding three.js's animation frames as well also stops the panel's edits from
# reaching the planner.)
HIDE_SCENE = "div:has(> canvas) { display: none !important; }"


@contextmanager
def scene_shown(page):
    """The page with its 3D view drawn (hidden otherwise: see HIDE_SCENE)."""
    page.scene_style.evaluate("e => e.remove()")
    try:
        yield
    finally:
        page.scene_style = page.add_style_tag(content=HIDE_SCENE)


def shot(page, name, settle_s=0.0):
    """A screenshot of the page with its 3D view, after ``settle_s`` of drawing."""
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    # viser's "Software WebGL rendering detected" notice is expected headless: keep it out.
    page.add_style_tag(content=".mantine-Notification-root { display: none !important; }")
    path = ARTIFACTS / name
    with scene_shown(page):
        time.sleep(settle_s)
        page.screenshot(path=str(path), timeout=120_000)  # the first frame compiles its shaders
    return path


def test_page_loads_connects_and_renders(planner, page):
    st = planner.state()
    assert st["port"] == int(planner.url.rsplit(":", 1)[1]) and st["url"].startswith("http://127.0.0.1:")
    assert st["n_poses"] == 5 and not st["has_result"]
    # The panel shows the task and the two arms' controls; the 3D canvas is there.
    page.get_by_text("planner_small", exact=False).first.wait_for()
    assert row(page, "kaa: x [m]").locator("input").count() == 2
    assert page.locator("canvas").count() >= 1
    shot(page, "planner_first_frame.png")  # the first frame stalls ~5 s in software WebGL
    path = shot(page, "planner_loaded.png", settle_s=1.0)
    assert path.stat().st_size > 10_000
    print(f"planner start-up {planner.startup_s:.1f} s, page connected in {page.connect_s:.1f} s")


def test_invalid_edits_show_the_message_and_change_nothing(planner, page):
    before = planner.state()["config"]
    fill(page, "Mass [kg]", -1)
    st = planner.wait(lambda s: s["message_kind"] == "error", 10, "the negative-mass message")
    assert "object_mass_kg" in st["message"] and ">= 0" in st["message"]
    assert st["config"] == before
    page.get_by_text("must be >= 0", exact=False).first.wait_for()
    # The field goes back to the task's value.
    assert float(row(page, "Mass [kg]").locator("input").first.input_value()) == before["object_mass_kg"]
    # Inverted bounds: kaa's x lower bound above its upper bound.
    fill(page, "kaa: x [m]", 0.5, index=0)
    st = planner.wait(lambda s: s["message_kind"] == "error" and "min > max" in s["message"], 10,
                      "the inverted-bounds message")
    assert "arms[0].base.x" in st["message"]
    assert st["config"] == before


def test_gui_edits_change_the_saved_config(planner, page, workdir):
    from jaxsoft import load_task

    fill(page, "Mass [kg]", 0.8)
    planner.wait(lambda s: s["config"]["object_mass_kg"] == 0.8 and s["message_kind"] != "error", 10, "the mass")
    fill(page, "kaa: x [m]", -0.3, index=1)  # kaa's x upper bound: 0 -> -0.3
    planner.wait(lambda s: s["config"]["arms"][0]["base"]["x"] == [-2.0, -0.3], 10, "kaa's x bound")
    out = workdir / "edited.toml"
    fill(page, "Config to", out)
    page.get_by_role("button", name="Save config").click()
    planner.wait(lambda s: s["saved"].get("config") == str(out), 10, "the saved config")
    task = load_task(out)
    assert task.object_mass_kg == 0.8
    assert (task.arms[0].base[0].lower, task.arms[0].base[0].upper) == (-2.0, -0.3)
    assert task.arms[1].base[0].free and task.settings.seed == 3


def test_optimize_runs_live_and_matches_the_command_line(planner, page, workdir, env):
    config = workdir / "edited.toml"  # written by the previous test: the task as edited
    assert config.exists()
    slider = row(page, "Pose").locator("input[inputmode=decimal]")

    def round_trip(target):
        """Move the time slider in the page and wait until the planner has seen it [s]."""
        r0 = time.perf_counter()
        slider.fill(str(target))
        slider.press("Enter")
        planner.wait(lambda s: abs(s["t"] - target) < 1e-9 or s.get("score") is not None, 120, "the slider")
        return time.perf_counter() - r0

    idle = [round_trip(v) for v in (1.0, 0.0)]  # the same, with nothing running
    row(page, "IK check").locator("input").first.click()
    page.get_by_role("button", name="Optimize").click()
    t0 = time.perf_counter()
    latencies, i = [], 0
    while time.perf_counter() - t0 < 300:
        st = planner.state()
        if st.get("score") is not None:  # the result is shown (its joint paths are planned next)
            break
        # The GUI answers while the optimisation runs (in a worker thread): move the slider.
        i += 1
        latencies.append(round_trip(round(0.05 * (1 + i % 40), 2)))
    else:
        pytest.fail(f"optimize did not finish: {planner.state().get('progress')}\n{planner.log()}")
    st = planner.state()
    assert st["message_kind"] != "error", st["message"]
    # The GA reported while it ran (chunks of generations), and the plot got those points.
    live = st["live"]
    assert len(live) >= 2 and any(g < total for g, _, _, total in live), live
    assert all(np.isfinite(b) and np.isfinite(m) and b >= m for _, b, m, _ in live)
    # The command line on the same config and seed (the tables are in the cache by now;
    # the planner plans its joint paths meanwhile).
    cli = subprocess.run([sys.executable, "-m", "jaxsoft.cli.main", "place", str(config), "--json", "--no-plots",
                          "--no-ik-check", "--out", str(workdir / "cli")], env=env, capture_output=True, text=True,
                         timeout=300)
    assert cli.returncode in (0, 1), cli.stderr[-2000:]
    cli_score = json.loads(cli.stdout)["score"]
    assert st["score"] == pytest.approx(cli_score, abs=1e-6)
    page.get_by_text(f"Score {cli_score:.3f}", exact=False).first.wait_for(timeout=10000)
    # The GUI kept answering while the optimisation ran: a GUI blocked by it would answer
    # once, after the whole run (tables, compile, GA), and the loop would end there.
    wall = st["optimize"]["wall_s"]
    # Every answer came within a quarter of the run (0.2-0.9 s each here, with the 3D view
    # hidden and a busy second core; seconds-long compiles holding the GIL would show).
    assert len(latencies) >= 3 and max(latencies) < 0.25 * wall, (latencies, wall)
    print(f"optimize wall {wall:.1f} s in the planner; GUI round trip: idle {np.median(idle):.2f} s, while "
          f"optimizing median {np.median(latencies):.2f} s, max {max(latencies):.2f} s over {len(latencies)}")


def test_time_slider_moves_the_arms(planner, page, workdir):
    st = planner.wait(lambda s: s["has_paths"] and not s["busy"] and s["q"], 300, "the joint paths of the result")
    q0 = st["q"]
    assert set(q0) == {"kaa", "baxter"}
    slider = row(page, "Pose").locator("input[inputmode=decimal]")
    slider.fill("3")
    slider.press("Enter")
    st = planner.wait(lambda s: abs(s["t"] - 3.0) < 1e-9, 10, "the slider at pose 3")
    moved = {k: float(np.max(np.abs(np.subtract(st["q"][k], q0[k])))) for k in q0}
    assert max(moved.values()) > 1e-3, moved
    page.get_by_text("Pose 3", exact=False).first.wait_for()
    # The result saves as a result.json that jaxsoft verify reads.
    from jaxsoft.verify import read_placement

    out = workdir / "result"
    fill(page, "Result folder", out)
    page.get_by_role("button", name="Save result").click()
    planner.wait(lambda s: s["saved"].get("result") == str(out / "result.json"), 10, "the saved result")
    placed = read_placement(out)
    assert [a.name for a in placed.arms] == ["kaa", "baxter"]
    np.testing.assert_allclose([a.base_vars for a in placed.arms], st["design"], atol=1e-9)
    page.set_viewport_size(ARTIFACT_VIEW)
    page.get_by_text("Score", exact=False).first.scroll_into_view_if_needed()  # the panel's top half
    path = shot(page, "planner.png", settle_s=3.0)
    if os.environ.get("JAXSOFT_PLANNER_SCREENSHOT"):  # e.g. docs/planner.png for the README
        target = Path(os.environ["JAXSOFT_PLANNER_SCREENSHOT"])
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(path, target)
