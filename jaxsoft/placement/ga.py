"""The genetic algorithm of thesis Sec. 4.2.3, as jitted ``lax.scan`` s over chunks of generations.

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
(and, up to floating-point reduction order, for any sharding). The generations run in
chunks (:class:`GAState` carried from one call to the next), so that a caller sees the
progress and can cancel between chunks; every chunk size gives the same result. With a ``mesh``, the
population axis is split over its devices (``jax.shard_map`` around the scoring, the only
expensive step); the selection runs on the global arrays.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.compile_cache import device_arrays, outside_traces
from jaxsoft.progress import CancelFlag, ProgressFn, check_cancelled, report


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


def vary(k_cross, k_mut, k_mval, p1, p2, lower, upper, mutation_prob):
    """Children (P, D) of parent pairs p1, p2 (P, D) (steps 2-3 above): each variable
    parent 1's, parent 2's or their mean (1/3 each), then with probability
    ``mutation_prob`` resampled uniformly in [lower, upper] (D,)."""
    P, D = p1.shape
    choice = jax.random.randint(k_cross, (P, D), 0, 3)
    child = jnp.where(choice == 0, p1, jnp.where(choice == 1, p2, 0.5 * (p1 + p2)))
    mutate = jax.random.uniform(k_mut, (P, D)) < mutation_prob
    return jnp.where(mutate, jax.random.uniform(k_mval, (P, D), lower.dtype, lower, upper), child)


def perturbed(key, x, g, generations: int, lower, upper, perturb):
    """``x`` (D,) moved uniformly within +-``perturb``, the bounds shrinking linearly to
    half from generation 0 to the last, clipped to [lower, upper]: the one child per
    generation drawn near the best (GA) or a design on the front (NSGA-II)."""
    shrink = 1.0 - 0.5 * g / max(generations - 1, 1)
    return jnp.clip(x + jax.random.uniform(key, lower.shape, lower.dtype, -1.0, 1.0) * perturb * shrink, lower, upper)


def chunk_size(generations: int, chunk: int | None) -> int:
    """Generations per call of a program's ``advance``: ``chunk`` within [1, generations],
    default all of them (one call)."""
    return generations if chunk is None else max(1, min(int(chunk), generations))


def blank_population(score_fn, params, population: int, lower):
    """The zeros a program's state holds before the first generation is drawn: a
    population (P, D) of float32 and each output of ``score_fn`` for it."""
    pop = jax.ShapeDtypeStruct((population, int(np.shape(lower)[0])), jnp.float32)
    scored = jax.eval_shape(score_fn, params, pop)
    if not outside_traces():  # inside a jit (ga_function): zeros the program makes, not constants in it
        return jnp.zeros(pop.shape, pop.dtype), tuple(jnp.zeros(s.shape, s.dtype) for s in scored)
    # NumPy zeros placed on the device: jnp.zeros is a small program each, lowered in every process
    return device_arrays((np.zeros(pop.shape, pop.dtype), tuple(np.zeros(s.shape, s.dtype) for s in scored)))


def draw_first(score_fn, params, state, lower, upper):
    """The key that follows ``state.key``, the random first generation (uniform over
    [lower, upper], shaped as ``state.population``) and what ``score_fn`` returns for it."""
    k_init, key = jax.random.split(state.key)
    pop = jax.random.uniform(k_init, state.population.shape, lower.dtype, lower, upper)
    return key, pop, score_fn(params, pop)


def started(state, first_generation):
    """``first_generation(state)`` while no generation has run (``state.generation`` 0),
    else the state as it is: traced, so one program serves the first and later chunks."""
    return jax.lax.cond(state.generation == 0, first_generation, lambda s: s, state)


def scan_generations(generation, skip, carry, start, generations: int, chunk: int, dtype):
    """``jax.lax.scan`` of ``generation(carry, g)`` over the ``chunk`` generations from
    ``start``; past ``generations`` (a padded last chunk) ``skip(carry, g)`` instead."""
    def step(carry, g):
        if generations % chunk == 0:
            return generation(carry, g)
        return jax.lax.cond(g < generations, generation, skip, carry, g)

    return jax.lax.scan(step, carry, (start + jnp.arange(chunk, dtype=jnp.int32)).astype(dtype))


class GAState(NamedTuple):
    """Everything the GA carries from one generation to the next (a pytree): the
    ``jax.random`` key, population (P, D), its scores (P,), the OR-accumulated flags and
    the number of generations run so far (int32 ())."""

    key: jax.Array
    population: jax.Array
    scores: jax.Array
    flags: jax.Array
    generation: jax.Array


class GenerationsProgram(NamedTuple):
    """A jitted genetic algorithm for one scoring function and sizes, run ``chunk``
    generations per call of ``advance(params, state, lower, upper, perturb,
    mutation_prob)`` from the state its ``start(params, key, lower)`` returns."""

    advance: object
    score_fn: object
    population: int
    generations: int
    chunk: int


class GAProgram(GenerationsProgram):
    """The jitted GA for one scoring function and sizes: ``advance(params, state, lower,
    upper, perturb, mutation_prob) -> (state, max (C,), mean (C,))`` runs the next
    C = ``chunk`` generations (past ``generations`` a padded chunk leaves the state as
    it is); from the state of :meth:`start` (generation 0) it first draws and scores the
    random first generation. One program serves every chunk, so the chunked GA compiles
    what the one-shot GA compiles."""

    __slots__ = ()

    def start(self, params, key, lower) -> GAState:
        """The state before the first generation is drawn: only its key is set."""
        pop, (scores, flags) = blank_population(self.score_fn, params, self.population, lower)
        return GAState(key, pop, scores, flags, jnp.zeros((), jnp.int32))


@functools.lru_cache(maxsize=32)
def ga_program(score_fn, population: int, generations: int, chunk: int | None = None, mesh=None) -> GAProgram:
    """The jitted GA for one scoring function and population/generation/chunk sizes
    (cached, so repeated runs with new values never recompile). ``chunk`` generations run
    per call of ``advance`` (default all of them: one call)."""
    P, G = int(population), int(generations)
    C = chunk_size(G, chunk)
    score = _sharded(score_fn, mesh)

    def first_generation(params, state, lower, upper):
        key, pop, (scores, flags) = draw_first(score, params, state, lower, upper)
        return GAState(key, pop, scores, flags, state.generation)

    def advance(params, state, lower, upper, perturb, mutation_prob):
        state = started(state, lambda s: first_generation(params, s, lower, upper))

        def generation(carry, g):
            key, pop, scores, flags = carry
            key, k_pa, k_pb, k_cross, k_mut, k_mval, k_pert = jax.random.split(key, 7)
            p1 = pop[jax.random.permutation(k_pa, P)]
            p2 = pop[jax.random.permutation(k_pb, P)]
            child = vary(k_cross, k_mut, k_mval, p1, p2, lower, upper, mutation_prob)
            pert = perturbed(k_pert, pop[jnp.argmax(scores)], g, G, lower, upper, perturb)
            cand = child.at[P - 1].set(pert)
            c_scores, c_flags = score(params, cand)
            flags = jnp.maximum(flags, c_flags)
            pool_x = jnp.concatenate([pop, cand[: P - 1]])
            pool_s = jnp.concatenate([scores, c_scores[: P - 1]])
            top_s, top_i = jax.lax.top_k(pool_s, P - 1)
            new_pop = jnp.concatenate([pool_x[top_i], pert[None]])
            new_scores = jnp.concatenate([top_s, c_scores[P - 1:]])
            return (key, new_pop, new_scores, flags), (new_scores.max(), new_scores.mean())

        def skip(carry, g):
            return carry, (carry[2].max(), carry[2].mean())

        carry, (mx, mean) = scan_generations(generation, skip, state[:4], state.generation, G, C, lower.dtype)
        return GAState(*carry, jnp.minimum(state.generation + C, G)), mx, mean

    return GAProgram(jax.jit(advance), score_fn, P, G, C)


def program_args(lower, upper, perturb, mutation_prob) -> tuple:
    """The box [lower, upper] (D,), the perturbation bounds (D,) and the mutation
    probability as the float32 arrays that a program's ``advance`` takes."""
    return device_arrays(tuple(np.asarray(a, np.float32) for a in (lower, upper, perturb, mutation_prob)))


def compile_program(prog: GenerationsProgram, params, lower, upper, perturb, mutation_prob, *,
                    progress: ProgressFn | None = None, message: str = "") -> GenerationsProgram:
    """``prog`` with ``advance`` compiled ahead of time for these arguments' shapes (so
    that a caller can time the compile apart from the run); ``progress`` gets a "compile"
    event (``message``) before and one after."""
    report(progress, "compile", 0, 1, message)
    state = prog.start(params, jax.random.key(0), lower)
    prog = prog._replace(advance=prog.advance.lower(params, state, lower, upper, perturb, mutation_prob).compile())
    report(progress, "compile", 1, 1)
    return prog


def ga_function(score_fn, population: int, generations: int, mesh=None):
    """The whole GA as one jitted function ``f(params, key, lower, upper, perturb,
    mutation_prob) -> GAResult`` (all generations in one call)."""
    prog = ga_program(score_fn, population, generations, None, mesh)

    def run(params, key, lower, upper, perturb, mutation_prob):
        state = prog.start(params, key, lower)
        state, mx, mean = prog.advance(params, state, lower, upper, perturb, mutation_prob)
        return _result(prog, state, mx, mean)

    return jax.jit(run)


def _result(prog: GAProgram, state: GAState, max_history, mean_history) -> GAResult:
    ib = jnp.argmax(state.scores)
    return GAResult(state.population[ib], state.scores[ib], max_history[:prog.generations],
                    mean_history[:prog.generations], state.population, state.scores, state.flags,
                    prog.population * (prog.generations + 1))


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
           mutation_prob: float = 1.0 / 3.0, mesh=None, chunk_generations: int | None = None,
           progress: ProgressFn | None = None, cancel: CancelFlag | None = None, program: GAProgram | None = None,
           ) -> GAResult:
    """Maximise ``score_fn`` over the box [lower, upper] (D,) with the GA above.

    perturb (D,): perturbation bounds of the best design's copy (first generation; half by
    the last). Returns a :class:`GAResult`. ``population`` must be >= 4 (a multiple of the
    device count when ``mesh`` is given: see :func:`population_for`).

    The generations run ``chunk_generations`` at a time (default: all in one call); the
    result is the same for every chunk size. After each chunk ``progress`` gets an
    "optimize" event (generations done, best and mean score) and ``cancel`` (anything
    with ``is_set()``) is checked before the next is started: set, the run stops with
    :class:`jaxsoft.errors.Cancelled`. (The next chunk is queued before the last one's
    event is sent, so a flag set from the callback stops the run one chunk later.)
    ``program`` may give the (already compiled) :func:`ga_program` to use.
    """
    prog = program or ga_program(score_fn, int(population), int(generations), chunk_generations, mesh)
    lower, upper, perturb, mutation_prob = program_args(lower, upper, perturb, mutation_prob)
    state = prog.start(params, key, lower)
    mx, mean = [], []
    for done in range(prog.chunk, prog.generations + prog.chunk, prog.chunk):
        check_cancelled(cancel, f"the GA (after {done - prog.chunk} of {prog.generations} generations)")
        # Dispatch the next chunk before reading the last one's scores, so that the
        # device never waits for the host (reading them waits for that chunk only).
        state, m, a = prog.advance(params, state, lower, upper, perturb, mutation_prob)
        if progress is not None and mx:
            _report_chunk(progress, prog, mx[-1], mean[-1], done - prog.chunk)
        mx.append(m)
        mean.append(a)
    if progress is not None:
        _report_chunk(progress, prog, mx[-1], mean[-1], prog.generations)
    cat = (lambda h: h[0]) if len(mx) == 1 else jnp.concatenate
    return _result(prog, state, cat(mx), cat(mean))


def _report_chunk(progress, prog: GAProgram, mx, mean, done: int) -> None:
    """An "optimize" event for a finished chunk (histories (C,)) that ends at generation ``done``."""
    i = (done - 1) % prog.chunk
    mx, mean = jax.device_get((mx, mean))  # on the host: indexing the device arrays is a program per index
    report(progress, "optimize", done, prog.generations, best=float(mx[i]), mean=float(mean[i]))
