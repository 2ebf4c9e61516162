"""Shared fixtures: the shipped robots and a non-shipped URDF, with Pinocchio references."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile

# Tests run on CPU; two host devices let the sharding tests run without a GPU. XLA's CPU
# backend without LLVM optimisation: the suite's time is mostly compiling small programs,
# and unoptimised code compiles faster than it runs slower (measured on 2 cores: 30 % less
# CPU for the kinematics, IK, calibration and GA tests, 21 % less for the MuJoCo/MJX,
# carry and bridge ones). Results agree to float rounding (float32 manipulability near a
# singularity moved by 1e-5: tests/test_tables.py). Subprocesses (the command-line tests)
# inherit it.
os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=2 --xla_backend_optimization_level=0")
# The tests must not fill the user's compilation cache (jaxsoft.compile_cache), but they
# share one of their own: the process that loads this first (xdist's controller, before it
# starts the workers) makes a temporary folder that the workers and the command-line tests'
# subprocesses inherit, and removes it at exit. Programs compiled by one test file are then
# loaded by the others (the calibration, IK and path planner programs recur across files):
# a whole-suite run took 8 min 11 s of CPU against 8 min 41 s with the cache off.
if "JAXSOFT_COMPILE_CACHE" not in os.environ:
    os.environ["JAXSOFT_COMPILE_CACHE"] = tempfile.mkdtemp(prefix="jaxsoft-test-xla-")
    atexit.register(shutil.rmtree, os.environ["JAXSOFT_COMPILE_CACHE"], ignore_errors=True)

import numpy as np
import pytest

import jaxsoft
from jaxsoft.robot.registry import package_data_path, shipped_robots

ROBOT_NAMES = list(shipped_robots())  # every shipped robot: adding a robot file adds it to the tests


def panda_urdf():
    return package_data_path("example-robot-data", "panda_description/urdf/panda.urdf")


def ur5_urdf():
    return package_data_path("example-robot-data", "ur_description/urdf/ur5_robot.urdf")


# Kinova Jaco 2 (6 DoF, joints 1, 4 and 6 continuous): the continuous-joint robot of the tests.
KINOVA_CHAIN = ("j2s6s200_link_base", "j2s6s200_end_effector")


def kinova_urdf():
    return package_data_path("example-robot-data", "kinova_description/robots/kinova.urdf")


@pytest.fixture(scope="session")
def kaa():
    return jaxsoft.load_robot("kaa")


@pytest.fixture(scope="session")
def king_louie():
    return jaxsoft.load_robot("king_louie")


@pytest.fixture(scope="session")
def baxter():
    return jaxsoft.load_robot("baxter_left")


def random_q(robot, n, seed=0):
    rng = np.random.default_rng(seed)
    lo, hi = robot.sampling_limits()  # one turn for a continuous joint
    return rng.uniform(lo, hi, size=(n, robot.n_joints))


@pytest.fixture(scope="module")
def own_table_cache(tmp_path_factory):
    """Tables (and the planner's mesh caches) in a temporary folder for one test module,
    not the user's ~/.cache (use with ``pytestmark = pytest.mark.usefixtures(...)``)."""
    old = os.environ.get("JAXSOFT_CACHE")
    os.environ["JAXSOFT_CACHE"] = str(tmp_path_factory.mktemp("cache"))
    yield
    if old is None:
        os.environ.pop("JAXSOFT_CACHE", None)
    else:
        os.environ["JAXSOFT_CACHE"] = old
