"""The genetic algorithm: near the exhaustive optimum on a 2-variable task, deterministic
per seed, and the same when its population is sharded over two CPU devices."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsoft.placement.ga import ga_function, population_mesh, run_ga
from jaxsoft.placement.objective import fold_bin_scores, make_objective, score_population

from placement_stubs import XY_SPEC as SPEC, bin_centres_xy, free_xy, per_bin, three_pose_path


@pytest.fixture(scope="module")
def two_var_task():
    """One arm whose base may move in x and y; every orientation reached, manipulability a
    smooth bump in tip position (max near (0.3, -0.2)), the object visits 3 poses."""
    cx, cy = bin_centres_xy(SPEC)
    w = per_bin(np.exp(-((cx[:, None] - 0.3) ** 2 + (cy[None, :] + 0.2) ** 2) / 0.3) + 0.3 * np.exp(
        -((cx[:, None] + 0.6) ** 2 + (cy[None, :] - 0.6) ** 2) / 0.05), SPEC)  # a second, lower peak
    folded = fold_bin_scores(np.ones(SPEC.size, bool), w, np.full(w.size, 100.0, np.float32), SPEC,
                             weight_per_arm_n=1.0)
    obj = make_objective([folded], [0], three_pose_path(), np.eye(4)[None], np.zeros((1, 6)), free_xy(1))
    return obj, np.array([-1.0, -1.0]), np.array([1.0, 1.0])


def test_ga_within_one_percent_of_exhaustive_grid(two_var_task):
    obj, lo, hi = two_var_task
    g = np.linspace(lo, hi, 401)  # 5 mm steps, 10x finer than the bins
    X = np.stack(np.meshgrid(g[:, 0], g[:, 1], indexing="ij"), -1).reshape(-1, 2)
    grid_best = float(np.asarray(jax.jit(score_population)(obj, jnp.asarray(X, jnp.float32))[0]).max())
    res = run_ga(score_population, obj, lo, hi, np.array([0.1, 0.1]), key=jax.random.key(0),
                 population=100, generations=40)
    assert grid_best > 0
    assert float(res.best_score) >= 0.99 * grid_best, (float(res.best_score), grid_best)
    assert float(res.best_score) <= grid_best + 1e-4  # the grid is the optimum of a piecewise-constant objective
    # convergence history: the max never drops (elitism), and is the final best
    mx = np.asarray(res.max_history)
    assert np.all(np.diff(mx) >= -1e-6) and mx[-1] == pytest.approx(float(res.best_score))
    assert np.all(np.asarray(res.mean_history) <= mx + 1e-6)


def test_ga_is_deterministic_per_seed(two_var_task):
    obj, lo, hi = two_var_task
    kw = dict(population=64, generations=8)  # the sharding test's sizes: one compile serves both
    a = run_ga(score_population, obj, lo, hi, np.array([0.1, 0.1]), key=jax.random.key(3), **kw)
    b = run_ga(score_population, obj, lo, hi, np.array([0.1, 0.1]), key=jax.random.key(3), **kw)
    c = run_ga(score_population, obj, lo, hi, np.array([0.1, 0.1]), key=jax.random.key(4), **kw)
    np.testing.assert_array_equal(np.asarray(a.population), np.asarray(b.population))
    np.testing.assert_array_equal(np.asarray(a.max_history), np.asarray(b.max_history))
    assert not np.array_equal(np.asarray(a.population), np.asarray(c.population))
    # designs stay inside the bounds
    pop = np.asarray(a.population)
    assert np.all(pop >= lo - 1e-6) and np.all(pop <= hi + 1e-6)


def test_ga_sharded_over_two_cpu_devices_matches(two_var_task):
    if len(jax.devices()) < 2:
        pytest.skip("needs --xla_force_host_platform_device_count=2 (set by conftest before JAX starts)")
    obj, lo, hi = two_var_task
    mesh = population_mesh(jax.devices()[:2])
    kw = dict(population=64, generations=8)
    plain = run_ga(score_population, obj, lo, hi, np.array([0.1, 0.1]), key=jax.random.key(1), **kw)
    shard = run_ga(score_population, obj, lo, hi, np.array([0.1, 0.1]), key=jax.random.key(1), mesh=mesh, **kw)
    np.testing.assert_allclose(np.asarray(shard.max_history), np.asarray(plain.max_history), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(shard.best_x), np.asarray(plain.best_x), rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(shard.flags), np.asarray(plain.flags))
    # the scoring really ran as two shards: the compiled program splits the population
    f = ga_function(score_population, 64, 8, mesh)
    args = (obj, jax.random.key(1), jnp.asarray(lo, jnp.float32), jnp.asarray(hi, jnp.float32),
            jnp.full(2, 0.1, jnp.float32), jnp.float32(1 / 3))
    text = f.lower(*args).as_text()
    assert "32x2xf32" in text  # each device scores 32 of the 64 designs


@pytest.mark.parametrize("chunk", [1, 3, 8])  # 3 leaves a padded last chunk
def test_ga_in_chunks_is_bit_identical_to_one_run(two_var_task, chunk):
    obj, lo, hi = two_var_task
    kw = dict(population=64, generations=8, key=jax.random.key(3))
    one = run_ga(score_population, obj, lo, hi, np.array([0.1, 0.1]), **kw)
    events = []
    res = run_ga(score_population, obj, lo, hi, np.array([0.1, 0.1]), chunk_generations=chunk,
                 progress=events.append, **kw)
    for name in ("best_x", "best_score", "max_history", "mean_history", "population", "scores", "flags"):
        np.testing.assert_array_equal(np.asarray(getattr(res, name)), np.asarray(getattr(one, name)), err_msg=name)
    # one event per chunk, with the generations done and that generation's best and mean
    done = [e.done for e in events]
    assert done == sorted(set(min(g, 8) for g in range(chunk, 8 + chunk, chunk))) and done[-1] == 8
    assert all(e.stage == "optimize" and e.total == 8 for e in events)
    for e in events:
        assert e.best == float(one.max_history[e.done - 1]) and e.mean == float(one.mean_history[e.done - 1])


def test_ga_cancel_between_chunks(two_var_task):
    import threading

    from jaxsoft.errors import Cancelled

    obj, lo, hi = two_var_task
    stop, seen = threading.Event(), []

    def progress(e):  # the caller (e.g. a planner's stop button) sets the flag after 2 generations
        seen.append(e.done)
        if e.done >= 2:
            stop.set()

    # the third generation was queued before the second's event: the run stops after it
    with pytest.raises(Cancelled, match="after 3 of 8 generations"):
        run_ga(score_population, obj, lo, hi, np.array([0.1, 0.1]), key=jax.random.key(3), population=64,
               generations=8, chunk_generations=1, progress=progress, cancel=stop)
    assert seen == [1, 2]
    # a flag already set stops the run before anything is computed
    with pytest.raises(Cancelled):
        run_ga(score_population, obj, lo, hi, np.array([0.1, 0.1]), key=jax.random.key(3), population=64,
               generations=8, cancel=stop)
