"""Fuzz the command line in-process (issue 12, "What it must show"): generated task
configs (TOML) for ``place``, result.json files for ``verify``, pose CSVs for
``calibrate`` and damaged table files for ``tables info`` go through ``jaxsoft.cli.main.main([...])``; each must end in success
(exit 0 or 1) or a one-line JaxsoftError (exit 2), never another exception, and no output
holds NaN or Infinity.

Bounded: examples are derandomized (the same every run) and cheap. ``place`` and
``verify`` stop where the work would start (the pipeline's ``place`` and
``verify_placement`` replaced by a stop: what is fuzzed is everything that reads and
checks the input); ``calibrate`` runs in full with one small compiled program (the
"deltas" model, consecutive pairs, 2 restarts: any 3 to 16 paired rows share it).
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from jaxsoft.cli.main import main

FUZZ = settings(derandomize=os.environ.get("JAXSOFT_FUZZ_EXAMPLES") is None, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


def _event(what: str):
    try:
        event(what)  # --hypothesis-show-statistics counts how the examples ended
    except Exception:  # noqa: BLE001 - outside a @given test (the base cases)
        pass


class Validated(Exception):
    """Raised by the stubs where the work would start: the input passed every check."""


@pytest.fixture(scope="module", autouse=True)
def stop_before_the_work():
    def stop(*args, **kwargs):
        raise Validated

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr("jaxsoft.placement.pipeline.place", stop)
        mp.setattr("jaxsoft.verify.run.verify_placement", stop)
        yield


def _strict_json(text: str, what: str):
    """``text`` parses as JSON without NaN or Infinity (which are not JSON)."""
    def refuse(name):
        raise AssertionError(f"{what} holds {name}")

    json.loads(text, parse_constant=refuse)


def run_cli(argv, out_dir=None):
    """main(argv) -> "validated" or the exit code; asserts the contract of a user error."""
    err, out = io.StringIO(), io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
            rc = main([str(a) for a in argv])
    except Validated:
        _event("validated")
        return "validated"
    e = err.getvalue().strip()
    _event(f"exit {rc}")
    assert rc in (0, 1, 2), (rc, e)
    if rc == 2:
        assert e and e.count("\n") == 0 and e.startswith("jaxsoft"), e
        assert "Traceback" not in e
    elif out.getvalue().lstrip().startswith("{"):  # --json
        _strict_json(out.getvalue(), "stdout")
    if out_dir is not None:  # every file the command wrote
        for p in Path(out_dir).rglob("*"):
            if p.is_file() and p.suffix == ".json" and p.name != "result.json":
                _strict_json(p.read_text(), str(p))
    return rc


# ------------------------------------------------------------------ generated values

SCALARS = (st.none() | st.booleans() | st.integers(-2**70, 2**70) | st.floats(allow_nan=True, allow_infinity=True)
           | st.sampled_from([0, -1, 1e-12, 1e12, 1e308, 2**63 - 1, "", "kaa", "nan", "inf", "1"])
           | st.text(max_size=6))
VALUES = st.recursive(SCALARS, lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=4), c, max_size=3),
                      max_leaves=8)


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v if x is not None) + "]"
    return "{" + ", ".join(f"{json.dumps(k, ensure_ascii=False)} = {toml_value(x)}"
                           for k, x in v.items() if x is not None) + "}"


def to_toml(d: dict) -> str:
    """TOML text of a dict (every table inline; None leaves the key out)."""
    return "".join(f"{json.dumps(k, ensure_ascii=False)} = {toml_value(v)}\n" for k, v in d.items() if v is not None)


def paths_of(d, prefix=()):
    """Every key path of a nested dict/list (lists by index)."""
    out = [prefix] if prefix else []
    items = d.items() if isinstance(d, dict) else enumerate(d) if isinstance(d, list) else ()
    for k, v in items:
        out += paths_of(v, prefix + (k,))
    return out


def mutate(base, data, n_max=3):
    """``base`` (deep-copied) with 1..n_max random edits: a value replaced, a key removed,
    an unknown key added, a number's sign flipped or scaled by 1e30."""
    d = json.loads(json.dumps(base))
    for _ in range(data.draw(st.integers(1, n_max), label="edits")):
        paths = paths_of(d)
        if not paths:
            break
        path = data.draw(st.sampled_from(paths), label="path")
        parent = d
        for k in path[:-1]:
            parent = parent[k]
        key, kind = path[-1], data.draw(st.sampled_from(["replace", "delete", "add", "scale"]), label="edit")
        if kind == "delete" and isinstance(parent, dict):
            del parent[key]
        elif kind == "add" and isinstance(parent[key], dict):
            parent[key][data.draw(st.text(min_size=1, max_size=5), label="new key")] = data.draw(VALUES)
        elif kind == "scale" and isinstance(parent[key], (int, float)) and not isinstance(parent[key], bool):
            parent[key] = parent[key] * data.draw(st.sampled_from([-1, 0, 1e30, 1e-30, 1e300]))
        else:
            parent[key] = data.draw(VALUES, label="value")
    return d


# ------------------------------------------------------------------ place: task configs

TASK = {
    "name": "fuzz", "object_mass_kg": 1.0, "seed": 0,
    "poses": {"kind": "path", "n": 4, "start": {"xyz": [0.0, 0.0, 0.0], "euler_xzx_deg": [0.0, 0.0, 0.0]},
              "end": {"xyz": [0.2, 0.0, 0.1], "euler_xzx_deg": [0.0, 0.0, 0.0]}},
    "optimizer": {"population": 8, "generations": 2, "perturb_m": 0.1, "perturb_deg": 10.0},
    "arms": [{"name": "left", "robot": "king_louie", "grasp": {"xyz": [0.0, -0.1, 0.0]},
              "base": {"x": [-1.5, 1.5], "y": [-1.5, 1.5], "z": 0.0, "a_deg": 0.0, "b_deg": [-180.0, 180.0],
                       "c_deg": 0.0}},
             {"name": "right", "robot": "kaa", "limits": "sim", "grasp": {"xyz": [0.0, 0.1, 0.0]},
              "table": {"dq_deg": 30.0},
              "base": {"x": [-1.5, 1.5], "y": [-1.5, 1.5], "z": [-0.5, 0.5], "b_deg": [-180.0, 180.0]}}],
}

FLAG_TEXT = st.sampled_from(["0", "-1", "3", "4", "1e9", "nan", "inf", "-inf", "1.5", "", "x", str(2**63 - 1),
                             "1000000000"])
PLACE_FLAGS = st.lists(st.tuples(st.sampled_from(["--population", "--generations", "--seed", "--perturb-m",
                                                  "--perturb-deg", "--mutation-prob"]), FLAG_TEXT), max_size=2)


def test_base_task_is_valid():
    """The fuzz starts from a task that passes every check (else it would fuzz nothing)."""
    with tempfile.TemporaryDirectory() as d:
        (Path(d) / "task.toml").write_text(to_toml(TASK))
        assert run_cli(["place", Path(d) / "task.toml", "--out", Path(d) / "out", "--no-ik-check", "--no-plots",
                        "--quiet"]) == "validated"


def write_input(path: Path, raw, edited) -> None:
    """The input file of a fuzz example: ``edited()`` (the valid document with random edits)
    where ``raw`` is None, else ``raw`` itself, bytes or text."""
    if raw is None:
        path.write_text(edited(), encoding="utf-8")
    elif isinstance(raw, bytes):
        path.write_bytes(raw)
    else:
        path.write_text(raw, encoding="utf-8")


@settings(FUZZ, max_examples=int(os.environ.get("JAXSOFT_FUZZ_EXAMPLES", 60)))
@given(data=st.data(), flags=PLACE_FLAGS, raw=st.one_of(st.none(), st.binary(max_size=40), st.text(max_size=40)))
def test_fuzz_place_config(data, flags, raw):
    with tempfile.TemporaryDirectory() as d:
        cfg = Path(d) / "task.toml"
        write_input(cfg, raw, lambda: to_toml(mutate(TASK, data)))
        argv = ["place", cfg, "--out", Path(d) / "out", "--no-ik-check", "--no-plots", "--quiet"]
        run_cli(argv + [x for f in flags for x in f], Path(d))


# ------------------------------------------------------------------ verify: result.json


@pytest.fixture(scope="module")
def result_dict():
    """A valid result.json of TASK (a design at the middle of each arm's box; the numbers
    only need to be consistent, the fuzz changes them anyway)."""
    from jaxsoft.placement.config import task_from_dict
    from jaxsoft.placement.result import PlacementResult

    task = task_from_dict(TASK, source="fuzz")
    A, K = task.n_arms, task.n_poses
    base_vars = np.zeros((A, 6))
    res = PlacementResult(
        task=task, best_x=np.concatenate([v[a.free_mask] for v, a in zip(base_vars, task.arms)]), score=0.5 * K * A,
        base_vars=base_vars, status=np.ones((K, A), np.int8), values=np.full((K, A), 0.5),
        max_history=np.linspace(0, 1, 3), mean_history=np.linspace(0, 0.5, 3), ever_reached=np.ones((K, A), bool),
        n_evaluated=24, population=8,
        timings={"tables_s": 0.0, "fold_s": 0.0, "compile_s": 0.0, "optimize_s": 0.0}, w_scale=[1.0] * A,
        weight_per_arm_n=4.9)
    return res.to_dict()


def test_base_result_is_valid(result_dict):
    with tempfile.TemporaryDirectory() as d:
        (Path(d) / "result.json").write_text(json.dumps(result_dict))
        assert run_cli(["verify", d, "--no-plots", "--quiet"]) == "validated"


@settings(FUZZ, max_examples=int(os.environ.get("JAXSOFT_FUZZ_EXAMPLES", 30)))
@given(data=st.data(), raw=st.one_of(st.none(), st.none(), st.binary(max_size=30), VALUES.map(json.dumps)))
def test_fuzz_verify_result(result_dict, data, raw):
    with tempfile.TemporaryDirectory() as d:
        # NaN as a value: Python writes NaN
        write_input(Path(d) / "result.json", raw, lambda: json.dumps(mutate(result_dict, data, n_max=2)))
        run_cli(["verify", d, "--no-plots", "--quiet"], None)


# ------------------------------------------------------------------ calibrate: pose CSVs

CAL_FLAGS = ["--json", "--model", "deltas", "--pairs", "consecutive", "--restarts", "2"]
HEADERS = ["t,x,y,z,qw,qx,qy,qz", "qw,qx,qy,qz,t,x,y,z", "t,x,y,z,qw,qx,qy", "t,x,y,z,qx,qy,qz,qw,extra", None]
CELLS = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.integers(-10, 10).map(str),
                  st.sampled_from(["", "nan", "inf", "1e308", "-0", "x", '"', "1,2"]), st.text(max_size=3))


def _stream_rows(data, seed):
    """Rows of a plausible stream (the generator's poses, then a fuzzed transformation:
    units, quaternion order, shuffled or shifted timestamps, dropped rows)."""
    from jaxsoft.calibration.simulate import opencv_protocol
    from jaxsoft.geometry_np import matrix_to_quat

    n = data.draw(st.integers(1, 12), label="rows")
    p = opencv_protocol(np.random.default_rng(seed), n_poses=n, noise=data.draw(st.booleans(), label="noise"))
    t = np.arange(n) * 0.5
    out = []
    for T in (p.T_A_a, p.T_B_b):
        pos, q, tt = T[:, :3, 3].copy(), matrix_to_quat(T[:, :3, :3]), t.copy()
        how = data.draw(st.sampled_from(["as is", "as is", "scale", "xyzw", "shuffle", "shift", "constant"]), label="how")
        if how == "scale":
            pos *= data.draw(st.sampled_from([1e3, 1e-3, 1e30, 1e300, -1.0]))
        elif how == "xyzw":
            q = q[:, [1, 2, 3, 0]]
        elif how == "shuffle":
            tt = tt[np.random.default_rng(seed).permutation(n)]
        elif how == "shift":
            tt = tt + data.draw(st.sampled_from([0.004, 0.3, 1e9]))
        elif how == "constant":
            pos[:] = pos[:1]
            q[:] = q[:1]
        out.append([[repr(float(x)) for x in (ti, *pi, *qi)] for ti, pi, qi in zip(tt, pos, q)])
    return out


def _fuzzed_rows(data):
    rows = data.draw(st.lists(st.lists(CELLS, min_size=6, max_size=10), max_size=6), label="rows")
    return [[c for c in r] for r in rows]


@settings(FUZZ, max_examples=int(os.environ.get("JAXSOFT_FUZZ_EXAMPLES", 40)))
@given(data=st.data(), seed=st.integers(0, 3), mode=st.sampled_from(["stream", "stream", "stream", "cells", "edit"]),
       header=st.sampled_from(HEADERS))
def test_fuzz_calibrate_csv(data, seed, mode, header):
    with tempfile.TemporaryDirectory() as d:
        a_rows, b_rows = _stream_rows(data, seed)
        if mode == "cells":
            b_rows = _fuzzed_rows(data)
        elif mode == "edit" and b_rows:
            k = data.draw(st.integers(0, len(b_rows) - 1), label="row")
            b_rows[k] = b_rows[k][:]
            b_rows[k][data.draw(st.integers(0, 7), label="col")] = data.draw(CELLS, label="cell")
        files = []
        for name, rows, head in (("a.csv", a_rows, HEADERS[0]), ("b.csv", b_rows, header)):
            text = "".join(f"{line}\n" for line in ([head] if head else []) + [",".join(r) for r in rows])
            (Path(d) / name).write_text(text, encoding="utf-8")
            files.append(Path(d) / name)
        run_cli(["calibrate", *files, *CAL_FLAGS], d)


def test_calibrate_fuzz_program_is_one():
    """The cheap options the fuzz uses do calibrate: good streams give ok, exit 0."""
    from jaxsoft.calibration import write_pose_csv
    from jaxsoft.calibration.simulate import opencv_protocol

    p = opencv_protocol(np.random.default_rng(1))
    with tempfile.TemporaryDirectory() as d:
        write_pose_csv(os.path.join(d, "a.csv"), np.arange(10) * 0.5, p.T_A_a)
        write_pose_csv(os.path.join(d, "b.csv"), np.arange(10) * 0.5, p.T_B_b)
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            assert main(["calibrate", os.path.join(d, "a.csv"), os.path.join(d, "b.csv"), *CAL_FLAGS]) == 0
        assert json.loads(out.getvalue())["status"] == "ok"


# ------------------------------------------------------------------ tables info: table files


@pytest.fixture(scope="module")
def table_bytes(tmp_path_factory):
    """A saved table (random values, no build) as bytes."""
    import jax.numpy as jnp

    from jaxsoft.tables import Table, TableSpec
    from jaxsoft.tables.store import save_table

    spec = TableSpec(lower=(0, 0, 0), upper=(1, 1, 1), d_xyz=(0.25, 0.25, 0.25), d_rot=math.radians(120))
    rng = np.random.default_rng(0)
    reached = rng.random(spec.size) < 0.2
    val = lambda s: jnp.asarray(np.where(reached, rng.random(spec.size) * s, 0).astype(np.float32))  # noqa: E731
    t = Table(reached=jnp.asarray(reached), w_max=val(0.3), payload_at_w=val(20), payload_best=val(30),
              hits=jnp.asarray(reached.astype(np.int32)), spec=spec, robot_name="kaa",
              robot_fingerprint="0123456789abcdef", n_configurations=100, n_outside=3)
    return save_table(t, tmp_path_factory.mktemp("table") / "t.jxtable").read_bytes()


@settings(FUZZ, max_examples=int(os.environ.get("JAXSOFT_FUZZ_EXAMPLES", 40)))
@given(data=st.data(), edit=st.sampled_from(["truncate", "flip", "append", "splice"]))
def test_fuzz_tables_info(table_bytes, data, edit):
    """A damaged table file: ``tables info`` shows it (exit 0, when the damage missed
    everything checked) or refuses it in one line naming the file."""
    b = bytearray(table_bytes)
    k = data.draw(st.integers(0, len(b) - 1), label="offset")
    if edit == "truncate":
        b = b[:k]
    elif edit == "flip":
        b[k] ^= data.draw(st.integers(1, 255), label="xor")
    elif edit == "append":
        b += data.draw(st.binary(min_size=1, max_size=16), label="tail")
    else:
        b[k:k] = data.draw(st.binary(min_size=1, max_size=16), label="insert")
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "t.jxtable"
        path.write_bytes(bytes(b))
        run_cli(["tables", "info", path, "--json"])
