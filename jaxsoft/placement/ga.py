"""The genetic algorithm of thesis Sec. 4.2.3, as one jitted ``lax.scan`` over generations.

Generic over a population scoring function ``score_fn(params, x (P, D)) -> (scores (P,),
flags)`` where ``flags`` is any int32 array that is OR-accumulated (max) over every
design scored (the placement objective uses it to record which poses some design reached).

Each generation (thesis Sec. 4.2.3):
1. random pairing: two random permutations of the population give P parent pairs;
2. crossover: each variable of the child is parent 1's, parent 2's or their mean (1/3
   each);
3. mutation: each variable is, with probability ``mutation_prob`` (1/3 in the thesis),
   resampled uniformly within its bounds (the thesis says "a probability of mutation" per
   child without saying how many variables; per variable is our reading);
4. a perturbed copy of the best design (uniform in +-perturbation bounds, clipped to the
   variable bounds; the bounds shrink linearly to half by the last generation) replaces
   one child;
5. parents and children are ranked together; the best P - 1 and the perturbed copy form
   the next generation (so the best design is never lost and the perturbed copy is always
   passed on).

Everything is explicit data: a ``jax.random`` key in, the same result out for the same key
(and, up to floating-point reduction order, for any sharding). With a ``mesh``, the
population axis is split over its devices (``jax.shard_map`` around the scoring, the only
expensive step); the selection runs on the global arrays.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


class GAResult(NamedTuple):
    """best_x (D,), best_score (), max_history (G,) and mean_history (G,) per generation
    (after selection), population (P, D) and scores (P,) of the last generation, flags
    (the scoring function's flags, OR-accumulated over every design scored) and
    n_evaluated (designs scored, int)."""

    best_x: jax.Array
    best_score: jax.Array
    max_history: jax.Array
    mean_history: jax.Array
    population: jax.Array
    scores: jax.Array
    flags: jax.Array
    n_evaluated: int


def _sharded(score_fn, mesh):
    """score_fn with its population axis split over ``mesh``'s first axis."""
    if mesh is None:
        return score_fn
    from jax.sharding import PartitionSpec as P

    axis = mesh.axis_names[0]

    def local(params, x):
        s, flags = score_fn(params, x)
        return s, jax.lax.pmax(flags, axis)

    # check_vma=False: the scorer's loop carries start replicated and become per-shard;
    # the flags are made replicated explicitly by the pmax above.
    return jax.shard_map(local, mesh=mesh, in_specs=(P(), P(axis)), out_specs=(P(axis), P()), check_vma=False)


@functools.lru_cache(maxsize=32)
def ga_function(score_fn, population: int, generations: int, mesh=None):
    """The jitted GA ``f(params, key, lower, upper, perturb, mutation_prob) -> GAResult``
    for one scoring function and population/generation counts (cached, so repeated runs
    with new values never recompile)."""
    P, G = int(population), int(generations)
    score = _sharded(score_fn, mesh)

    def run(params, key, lower, upper, perturb, mutation_prob):
        D = lower.shape[0]
        k_init, key = jax.random.split(key)
        pop = jax.random.uniform(k_init, (P, D), lower.dtype, lower, upper)
        scores, flags = score(params, pop)

        def generation(carry, g):
            key, pop, scores, flags = carry
            key, k_pa, k_pb, k_cross, k_mut, k_mval, k_pert = jax.random.split(key, 7)
            p1 = pop[jax.random.permutation(k_pa, P)]
            p2 = pop[jax.random.permutation(k_pb, P)]
            choice = jax.random.randint(k_cross, (P, D), 0, 3)
            child = jnp.where(choice == 0, p1, jnp.where(choice == 1, p2, 0.5 * (p1 + p2)))
            mutate = jax.random.uniform(k_mut, (P, D)) < mutation_prob
            child = jnp.where(mutate, jax.random.uniform(k_mval, (P, D), lower.dtype, lower, upper), child)
            best = pop[jnp.argmax(scores)]
            shrink = 1.0 - 0.5 * g / max(G - 1, 1)  # perturbation bounds shrink linearly to half
            pert = jnp.clip(best + jax.random.uniform(k_pert, (D,), lower.dtype, -1.0, 1.0) * perturb * shrink,
                            lower, upper)
            cand = child.at[P - 1].set(pert)
            c_scores, c_flags = score(params, cand)
            flags = jnp.maximum(flags, c_flags)
            pool_x = jnp.concatenate([pop, cand[: P - 1]])
            pool_s = jnp.concatenate([scores, c_scores[: P - 1]])
            top_s, top_i = jax.lax.top_k(pool_s, P - 1)
            new_pop = jnp.concatenate([pool_x[top_i], pert[None]])
            new_scores = jnp.concatenate([top_s, c_scores[P - 1:]])
            return (key, new_pop, new_scores, flags), (new_scores.max(), new_scores.mean())

        (key, pop, scores, flags), (mx, mean) = jax.lax.scan(
            generation, (key, pop, scores, flags), jnp.arange(G, dtype=lower.dtype))
        ib = jnp.argmax(scores)
        return GAResult(pop[ib], scores[ib], mx, mean, pop, scores, flags, P * (G + 1))

    return jax.jit(run)


def population_for(mesh, population: int) -> int:
    """The population rounded up to a multiple of the mesh's device count (for sharding)."""
    if mesh is None:
        return int(population)
    n = int(np.prod(mesh.devices.shape))
    return int(-(-population // n) * n)


def population_mesh(devices=None):
    """A 1-D mesh named "pop" over ``devices`` (default: all), or None for one device."""
    devices = list(jax.devices() if devices is None else devices)
    if len(devices) < 2:
        return None
    return jax.sharding.Mesh(np.array(devices), ("pop",))


def run_ga(score_fn, params, lower, upper, perturb, *, key, population: int, generations: int,
           mutation_prob: float = 1.0 / 3.0, mesh=None) -> GAResult:
    """Maximise ``score_fn`` over the box [lower, upper] (D,) with the GA above.

    perturb (D,): perturbation bounds of the best design's copy (first generation; half by
    the last). Returns a :class:`GAResult`. ``population`` must be >= 4 (a multiple of the
    device count when ``mesh`` is given: see :func:`population_for`).
    """
    f = ga_function(score_fn, int(population), int(generations), mesh)
    lower = jnp.asarray(lower, jnp.float32)
    return f(params, key, lower, jnp.asarray(upper, lower.dtype), jnp.asarray(perturb, lower.dtype),
             jnp.asarray(mutation_prob, lower.dtype))
