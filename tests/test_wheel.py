"""A non-editable install works: build the wheel, install it into a fresh virtual environment
outside the source tree, and run ``jaxsoft robots`` and a short ``jaxsoft place`` there.

The fresh environment gets the test environment's dependencies (JAX, Pinocchio, MuJoCo, ...)
through a ``.pth`` file instead of installing them again (minutes); only the jaxsoft wheel
is installed into it, so the robot files and task configs it finds are the wheel's package
data, not the checkout's.
"""

from __future__ import annotations

import json
import os
import shutil
import site
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ("pyproject.toml", "README.md", "LICENSE", "jaxsoft", "app")


def _run(args, cwd, env, timeout=300):
    out = subprocess.run([str(a) for a in args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert out.returncode == 0, f"{args}: exit {out.returncode}\n{out.stdout[-2000:]}\n{out.stderr[-4000:]}"
    return out


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    pytest.importorskip("setuptools")  # the build backend, used without build isolation (no network)
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    for name in SOURCES:  # a copy, so the build leaves nothing in the checkout
        path = ROOT / name
        if path.is_dir():
            shutil.copytree(path, src / name, symlinks=False,
                            ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info"))
        else:
            shutil.copy(path, src / name)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    env |= {"JAXSOFT_COMPILE_CACHE": "off", "JAX_PLATFORMS": "cpu", "PIP_NO_INPUT": "1",
            "PIP_DISABLE_PIP_VERSION_CHECK": "1"}
    _run([sys.executable, "-m", "pip", "wheel", src, "--no-deps", "--no-build-isolation", "-q", "-w", tmp / "dist"],
         tmp, env)
    (wheel,) = (tmp / "dist").glob("jaxsoft-*.whl")
    venv = tmp / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", venv], tmp, env)
    py = venv / "bin" / "python"
    purelib = Path(_run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], tmp, env)
                   .stdout.strip())
    # The dependencies: this environment's site-packages as plain paths (their .pth files, such
    # as the editable jaxsoft's, are not run), plus cmeel's path hook for Pinocchio.
    lines = [p for p in site.getsitepackages() if Path(p).is_dir()]
    if any((Path(p) / "cmeel_pth.py").exists() for p in lines):
        lines.append("import cmeel_pth")
    (purelib / "_jaxsoft_test_deps.pth").write_text("\n".join(lines) + "\n")
    _run([py, "-m", "pip", "install", "--no-deps", "--no-index", "-q", wheel], tmp, env)
    return venv, tmp / "work", env


def test_wheel_ships_robots_and_configs(installed):
    venv, work, env = installed
    work.mkdir(exist_ok=True)
    where = _run([venv / "bin" / "python", "-c",
                  "import jaxsoft, jaxsoft.shipped as s; print(jaxsoft.__file__); print(sorted(s.shipped_configs()))"],
                 work, env).stdout.splitlines()
    assert where[0].startswith(str(venv)), where  # the wheel, not the checkout
    assert "exp1_kaa_baxter" in where[1] and "board_traj1" in where[1]
    rows = json.loads(_run([venv / "bin" / "jaxsoft", "robots", "--json"], work, env).stdout)
    assert {"kaa", "king_louie", "baxter_left", "baxter_right"} <= {r["name"] for r in rows}
    assert all(r["source"].startswith(str(venv)) for r in rows if r["name"] in ("kaa", "king_louie"))


def test_wheel_places_a_shipped_task(installed):
    """``jaxsoft place`` on exp1 (from the wheel, by name, with small GA settings) with coarse
    tables, so it stays short; the tables go to a temporary cache."""
    venv, work, env = installed
    work.mkdir(exist_ok=True)
    # The shipped name resolves inside the installed package ...
    rc = subprocess.run([venv / "bin" / "jaxsoft", "place", "exp1_kaa_baxter", "--population", "2"],
                        cwd=work, env=env, capture_output=True, text=True, timeout=120)
    assert rc.returncode == 2 and "population" in rc.stderr and "Traceback" not in rc.stderr
    # ... and the same task with coarse tables runs to a result.
    data = tomllib.loads((ROOT / "configs" / "exp1_kaa_baxter.toml").read_text())
    coarse = {"kaa": {"dq_deg": 45.0, "d_xyz_m": 0.4, "d_rot_deg": 90.0},
              "baxter": {"sampling": "product", "n_samples": 20000, "d_xyz_m": 0.4, "d_rot_deg": 90.0}}
    for arm in data["arms"]:
        arm["table"] = coarse[arm["name"]]
    data["poses"]["n"] = 5
    from jaxsoft.placement.config import to_toml

    (work / "coarse.toml").write_text(to_toml(data))
    out = _run([venv / "bin" / "jaxsoft", "place", "coarse.toml", "--population", "32", "--generations", "3",
                "--out", "run", "--cache-dir", "tables", "--no-ik-check", "--no-plots", "--quiet"], work, env)
    result = json.loads((work / "run" / "result.json").read_text())
    assert len(result["bases"]) == 2 and "score" in out.stdout
    assert len(list((work / "tables").glob("*.jxtable"))) == 2
