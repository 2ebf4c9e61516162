"""Multi-objective placement (beyond the thesis): NSGA-II as jitted array programs, in chunks.

The thesis optimises one number per design. Force output, dexterity along the whole path
and the speed an object can be carried at pull in different directions, so a user is
better served by the set of designs that no other design beats on every count (the
Pareto front) than by one weighted sum. This module finds it with NSGA-II (Deb et al.
2002) written as operations on the whole population, no Python loop over designs:

- non-dominated sorting: the domination matrix of the pool of parents and children
  (N x N booleans), then fronts peeled off in a ``lax.while_loop`` (one matrix-vector
  product per front) until enough designs are ranked to fill the next generation;
- crowding distance: per objective one sort by (rank, value); a design's neighbours in
  its front are its neighbours in that order, the front's ends get infinity;
- selection: the best P of the pool by (rank, -crowding); parents by binary tournaments
  on the same order.

Variation is the thesis GA's (:func:`jaxsoft.placement.ga.vary`: crossover of parent,
parent or mean per variable, per-variable uniform mutation), and like the thesis GA one
child per generation is a perturbed copy of a design on the front (drawn at random; the
perturbation bounds shrink to half by the last generation). All objectives are maximised.

Like :mod:`jaxsoft.placement.ga` the generations run in chunks of one compiled program
(progress events and cancel checks between chunks; every chunk size gives the same
result). :func:`hypervolume` measures a front (exact for two objectives, Monte Carlo
beyond), :func:`pick` chooses a design from it by weights.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.placement.ga import (GenerationsProgram, blank_population, chunk_size, draw_first, perturbed,
                                  program_args, scan_generations, started, vary)
from jaxsoft.progress import CancelFlag, ProgressFn, check_cancelled, report


# ------------------------------------------------------------ sorting and crowding

def dominates(F):
    """dom[i, j]: design i dominates design j (at least as good in every objective and
    better in one; maximised). F (N, M) -> (N, N) bool."""
    ge = jnp.all(F[:, None, :] >= F[None, :, :], -1)
    gt = jnp.any(F[:, None, :] > F[None, :, :], -1)
    return ge & gt


def nondominated_ranks(F, need: int | None = None):
    """Front index of every design (0 = non-dominated), (N,) int32. Fronts are peeled off
    until at least ``need`` designs (default all) are ranked; the rest get rank N."""
    N = F.shape[0]
    need = N if need is None else need
    dom = dominates(F).astype(jnp.int32)
    count = dom.sum(0)  # how many designs dominate each one

    def cond(c):
        r, rank, count, done = c
        return (done < need) & (r < N)

    def body(c):
        r, rank, count, done = c
        front = (count == 0) & (rank == N)
        rank = jnp.where(front, r, rank)
        count = count - front.astype(jnp.int32) @ dom  # the front no longer dominates anyone
        count = jnp.where(front, -1, count)  # ranked: never again a front member
        return r + 1, rank, count, done + front.sum()

    _, rank, _, _ = jax.lax.while_loop(cond, body, (jnp.int32(0), jnp.full(N, N, jnp.int32), count, jnp.int32(0)))
    return rank


def crowding(F, rank):
    """Crowding distance (N,) of each design within its front: the sum over objectives
    of the gap between its two neighbours in the front, over the front's range; a
    front's extreme designs get +inf."""
    N, M = F.shape
    total = jnp.zeros(N, F.dtype)
    for m in range(M):
        order = jnp.lexsort((F[:, m], rank))
        v, r = F[order, m], rank[order]
        same_prev = jnp.concatenate([jnp.array([False]), r[1:] == r[:-1]])
        same_next = jnp.concatenate([r[1:] == r[:-1], jnp.array([False])])
        lo = jax.ops.segment_min(v, r, num_segments=N + 1)[r]
        hi = jax.ops.segment_max(v, r, num_segments=N + 1)[r]
        span = hi - lo
        gap = jnp.concatenate([v[2:] - v[:-2], jnp.zeros(2, F.dtype)])
        gap = jnp.roll(gap, 1)  # gap[i] = v[i+1] - v[i-1]
        d = jnp.where(span > 0, gap / jnp.where(span > 0, span, 1.0), 0.0)
        d = jnp.where(same_prev & same_next, d, jnp.inf)
        total = total.at[order].add(d)
    return total


def select(F, P: int):
    """Indices (P,) of the best P designs of F (N, M) by (front, -crowding), their ranks
    and crowding distances (NSGA-II's environmental selection)."""
    rank = nondominated_ranks(F, P)
    crowd = crowding(F, rank)
    order = jnp.lexsort((-crowd, rank))[:P]
    return order, rank[order], crowd[order]


# ---------------------------------------------------------------------- the program

class ParetoState(NamedTuple):
    """What NSGA-II carries between generations (a pytree): key, population (P, D), its
    objectives (P, M), ranks (P,) and crowding (P,), the OR-accumulated flags of the
    scoring function, and the generations run so far (int32 ())."""

    key: jax.Array
    population: jax.Array
    objectives: jax.Array
    rank: jax.Array
    crowd: jax.Array
    flags: jax.Array
    generation: jax.Array


class ParetoResult(NamedTuple):
    """The last generation: population (P, D), objectives (P, M), rank (P,) (0 = on the
    front); front_x (F, D) and front (F, M): the distinct designs of rank 0, best first by
    the first objective; front_size_history (G,); flags; n_evaluated."""

    population: np.ndarray
    objectives: np.ndarray
    rank: np.ndarray
    front_x: np.ndarray
    front: np.ndarray
    front_size_history: np.ndarray
    flags: np.ndarray
    n_evaluated: int


class ParetoProgram(GenerationsProgram):
    """The jitted NSGA-II (:func:`pareto_program`): ``advance(...) -> (state, front sizes (C,))``."""

    __slots__ = ()

    def start(self, params, key, lower) -> ParetoState:
        P = self.population
        pop, (F, flags) = blank_population(self.score_fn, params, P, lower)
        return ParetoState(key, pop, F, jnp.zeros(P, jnp.int32), jnp.zeros(P, F.dtype), flags, jnp.zeros((), jnp.int32))


def _tournament(key, rank, crowd, P):
    """P winners of binary tournaments (lower rank, then larger crowding wins)."""
    a, b = jax.random.randint(key, (2, P), 0, rank.shape[0])
    a_wins = (rank[a] < rank[b]) | ((rank[a] == rank[b]) & (crowd[a] >= crowd[b]))
    return jnp.where(a_wins, a, b)


@functools.lru_cache(maxsize=16)
def pareto_program(score_fn, population: int, generations: int, chunk: int | None = None) -> ParetoProgram:
    """The jitted NSGA-II for one scoring function ``score_fn(params, x (P, D)) ->
    (objectives (P, M), flags)`` and sizes (cached: new values never recompile)."""
    P, G = int(population), int(generations)
    C = chunk_size(G, chunk)

    def first_generation(params, state, lower, upper):
        key, pop, (F, flags) = draw_first(score_fn, params, state, lower, upper)
        idx, rank, crowd = select(F, P)  # sorted: the front first
        return ParetoState(key, pop[idx], F[idx], rank, crowd, flags, state.generation)

    def advance(params, state, lower, upper, perturb, mutation_prob):
        state = started(state, lambda s: first_generation(params, s, lower, upper))

        def generation(carry, g):
            key, pop, F, rank, crowd, flags = carry
            key, k_a, k_b, k_cross, k_mut, k_mval, k_front, k_pert = jax.random.split(key, 8)
            p1 = pop[_tournament(k_a, rank, crowd, P)]
            p2 = pop[_tournament(k_b, rank, crowd, P)]
            child = vary(k_cross, k_mut, k_mval, p1, p2, lower, upper, mutation_prob)
            # One child: a perturbed copy of a random design on the front (rank 0 comes first in pop).
            n0 = jnp.maximum((rank == 0).sum(), 1)
            pert = perturbed(k_pert, pop[jax.random.randint(k_front, (), 0, n0)], g, G, lower, upper, perturb)
            child = child.at[P - 1].set(pert)
            Fc, c_flags = score_fn(params, child)
            flags = jnp.maximum(flags, c_flags)
            pool_x = jnp.concatenate([pop, child])
            pool_F = jnp.concatenate([F, Fc])
            idx, rank, crowd = select(pool_F, P)
            carry = (key, pool_x[idx], pool_F[idx], rank, crowd, flags)
            return carry, (rank == 0).sum()

        def skip(carry, g):
            return carry, (carry[3] == 0).sum()

        carry, front_sizes = scan_generations(generation, skip, state[:6], state.generation, G, C, lower.dtype)
        return ParetoState(*carry, jnp.minimum(state.generation + C, G)), front_sizes

    return ParetoProgram(jax.jit(advance), score_fn, P, G, C)


def run_pareto(score_fn, params, lower, upper, perturb, *, key, population: int, generations: int,
               mutation_prob: float = 1.0 / 3.0, chunk_generations: int | None = None,
               progress: ProgressFn | None = None, cancel: CancelFlag | None = None,
               program: ParetoProgram | None = None) -> ParetoResult:
    """The Pareto front of ``score_fn`` over the box [lower, upper] (D,) (module
    docstring). ``progress`` gets an "optimize" event per chunk (message: the front's
    size); ``cancel`` is checked between chunks (:class:`jaxsoft.errors.Cancelled`)."""
    prog = program or pareto_program(score_fn, int(population), int(generations), chunk_generations)
    lower, upper, perturb, mutation_prob = program_args(lower, upper, perturb, mutation_prob)
    state = prog.start(params, key, lower)
    sizes = []
    for done in range(prog.chunk, prog.generations + prog.chunk, prog.chunk):
        check_cancelled(cancel, f"the multi-objective GA (after {done - prog.chunk} of {prog.generations} generations)")
        state, s = prog.advance(params, state, lower, upper, perturb, mutation_prob)
        sizes.append(s)
        if progress is not None:
            n = int(s[(min(done, prog.generations) - 1) % prog.chunk])
            report(progress, "optimize", min(done, prog.generations), prog.generations, f"Pareto front: {n} designs")
    hist = np.concatenate([np.asarray(s) for s in sizes])[:prog.generations]
    X, F, rank = (np.asarray(a) for a in (state.population, state.objectives, state.rank))
    fx, ff = front_of(X, F, rank)
    return ParetoResult(X, F, rank, fx, ff, hist, np.asarray(state.flags), prog.population * (prog.generations + 1))


def front_of(X, F, rank):
    """The distinct rank-0 designs (x (F, D), objectives (F, M)), sorted by the first
    objective (best first); designs with equal objectives count once."""
    on = np.asarray(rank) == 0
    X, F = np.asarray(X)[on], np.asarray(F)[on]
    _, first = np.unique(F, axis=0, return_index=True)
    X, F = X[first], F[first]
    order = np.lexsort(tuple(-F[:, m] for m in reversed(range(F.shape[1]))))
    return X[order], F[order]


# -------------------------------------------------------------- measuring a front

def nondominated(F) -> np.ndarray:
    """Mask (N,) of the designs of F (N, M) that no other design dominates (NumPy)."""
    F = np.asarray(F, float)
    ge = np.all(F[:, None] >= F[None], -1)
    gt = np.any(F[:, None] > F[None], -1)
    return ~np.any(ge & gt, axis=0)


def hypervolume(F, ref, *, n_samples: int = 1 << 20, seed: int = 0) -> float:
    """Hypervolume of the region that points F (N, M) dominate above the reference point
    ``ref`` (M,) (maximised objectives; points not above ref count for nothing). Exact
    for M = 2; for M > 2 a Monte Carlo estimate (``n_samples`` uniform points in the
    bounding box, relative error ~ 1/sqrt(n_samples))."""
    F = np.asarray(F, float)
    ref = np.asarray(ref, float)
    F = F[np.all(F > ref, axis=1)]
    if not len(F):
        return 0.0
    F = F[nondominated(F)]
    if F.shape[1] == 1:
        return float(F.max() - ref[0])
    if F.shape[1] == 2:
        F = F[np.argsort(-F[:, 0])]  # x descending: y ascending along the front
        xs = np.r_[F[:, 0], ref[0]]
        return float(np.sum((xs[:-1] - xs[1:]) * (F[:, 1] - ref[1])))
    top = F.max(0)
    box = float(np.prod(top - ref))
    rng = np.random.default_rng(seed)
    hit, done = 0, 0
    while done < n_samples:
        n = min(1 << 16, n_samples - done)
        u = ref + rng.random((n, F.shape[1])) * (top - ref)
        hit += int(np.any(np.all(F[None] >= u[:, None], -1), axis=1).sum())
        done += n
    return box * hit / n_samples


def pick(front, weights=None, index: int | None = None) -> int:
    """The index of a design of a front (F, M): ``index`` itself, or the largest weighted
    sum of the objectives, each scaled to [0, 1] over the front (weights (M,) >= 0,
    default equal)."""
    front = np.asarray(front, float)
    n = len(front)
    if index is not None:
        if not -n <= index < n:
            raise IndexError(f"front index {index} out of range: the front has {n} designs (0..{n - 1})")
        return int(index) % n
    w = np.ones(front.shape[1]) if weights is None else np.asarray(weights, float)
    if w.shape != (front.shape[1],) or np.any(w < 0) or not np.all(np.isfinite(w)) or w.sum() == 0:
        raise ValueError(f"weights must be {front.shape[1]} finite numbers >= 0, not all 0; got {weights!r}")
    lo, hi = front.min(0), front.max(0)
    scaled = np.where(hi > lo, (front - lo) / np.where(hi > lo, hi - lo, 1.0), 1.0)
    return int(np.argmax(scaled @ w))


# ------------------------------------------------------- placement's objectives

@dataclass(frozen=True)
class PlacementObjectives:
    """The multi-objective GA's scoring function for a placement objective (hashable, so
    its compiled program is cached): ``(obj, x (P, D)) -> (F (P, M), ok (K, A) int32)``.

    ``separate``: indices into ``obj.design_terms`` of the terms that are objectives of
    their own; the first objective is "score" (Algorithm 5 plus every other term, the
    single-objective GA's number) when ``with_score`` (else the separate terms only).
    A separable term's value is summed over the arms. Chunked like
    :func:`~jaxsoft.placement.objective.score_population` (bounded memory).
    """

    separate: tuple[int, ...] = ()
    with_score: bool = True

    def __call__(self, obj, x):
        from jaxsoft.placement.objective import design_term_columns, scan_population

        def objectives(xc, vals, pose):
            score = vals.sum(axis=(-2, -1))
            sep = {}
            for i, (term, v) in enumerate(zip(obj.design_terms, design_term_columns(obj, xc, pose))):
                v = v.sum(-1) if term.separable else v
                if i in self.separate:
                    sep[i] = v
                else:
                    score = score + v
            cols = ([score] if self.with_score else []) + [sep[i] for i in self.separate]
            return jnp.stack(cols, -1)

        return scan_population(obj, x, objectives)


# --------------------------------------------------- a placement's front, as data

@dataclass(frozen=True)
class ParetoFront:
    """The front of a multi-objective run: ``objectives`` (names, M), ``F`` (N, M) their
    values and ``X`` (N, D) the design vectors of the N designs (best first by the first
    objective), each design's base variables ``base_vars`` (N, A, 6) [m, rad] and grasp
    variables ``grasp_vars`` (N, A, 6) [m, rad] for arms ``arms``; which design was
    picked (``picked``; ``picked_by`` "index" or "weights", with ``weights``); NSGA-II's
    population, generations, front size per generation and designs evaluated."""

    objectives: tuple
    F: np.ndarray
    X: np.ndarray
    base_vars: np.ndarray
    grasp_vars: np.ndarray
    arms: tuple
    picked: int
    picked_by: str
    weights: tuple
    population: int
    generations: int
    front_size_history: np.ndarray
    n_evaluated: int

    def __len__(self) -> int:
        return int(self.F.shape[0])

    def to_dict(self) -> dict:
        from jaxsoft.placement.config import exact_degrees, grasp_offsets_dict

        designs = []
        for i in range(len(self)):
            designs.append({
                "index": i, "objectives": {n: float(v) for n, v in zip(self.objectives, self.F[i])},
                "x": [float(v) for v in self.X[i]],
                "bases": [{"arm": a, "xyz": [float(v) for v in b[:3]],
                           "euler_xzx_deg": [exact_degrees(float(v)) for v in b[3:]]}
                          for a, b in zip(self.arms, self.base_vars[i])],
                "grasps": [{"arm": a, "offsets": grasp_offsets_dict(g)} for a, g in zip(self.arms, self.grasp_vars[i])]})
        return {"objectives": list(self.objectives), "designs": designs,
                "picked": {"index": int(self.picked), "by": self.picked_by, "weights": [float(w) for w in self.weights]},
                "population": int(self.population), "generations": int(self.generations),
                "front_size_history": [int(v) for v in self.front_size_history], "n_evaluated": int(self.n_evaluated)}

    @classmethod
    def from_dict(cls, d: dict) -> "ParetoFront":
        from jaxsoft.placement.config import GRASP_KEYS

        names = tuple(str(n) for n in d["objectives"])
        ds = d["designs"]
        rad = lambda k, v: math.radians(float(v)) if k.endswith("_deg") else float(v)  # noqa: E731
        F = np.array([[float(e["objectives"][n]) for n in names] for e in ds]).reshape(-1, len(names))
        return cls(objectives=names, F=F,
                   X=np.array([e["x"] for e in ds], float).reshape(len(ds), -1),
                   base_vars=np.array([[b["xyz"] + [math.radians(float(v)) for v in b["euler_xzx_deg"]]
                                        for b in e["bases"]] for e in ds], float),
                   grasp_vars=np.array([[[rad(k, g["offsets"][k]) for k in GRASP_KEYS] for g in e["grasps"]]
                                        for e in ds], float),
                   arms=tuple(b["arm"] for b in ds[0]["bases"]) if ds else (),
                   picked=int(d["picked"]["index"]), picked_by=str(d["picked"]["by"]),
                   weights=tuple(float(w) for w in d["picked"].get("weights", [])),
                   population=int(d["population"]), generations=int(d["generations"]),
                   front_size_history=np.array(d.get("front_size_history", []), int), n_evaluated=int(d["n_evaluated"]))

    def summary(self) -> str:
        """The front as a table (one line per design, the picked one marked)."""
        w = max(10, *(len(n) + 2 for n in self.objectives))
        lines = [f"Pareto front: {len(self)} designs ({self.population} x {self.generations} generations, "
                 f"{self.n_evaluated:,} designs evaluated)",
                 f"{'':>2}{'index':>6}" + "".join(f"{n:>{w}}" for n in self.objectives)]
        for i in range(len(self)):
            mark = " *" if i == self.picked else "  "
            lines.append(f"{mark}{i:>6}" + "".join(f"{v:>{w}.4g}" for v in self.F[i]))
        how = (f"by weights {', '.join(f'{x:g}' for x in self.weights)} (objectives scaled to [0, 1] over the front)"
               if self.picked_by == "weights" else "by index")
        lines.append(f"picked design {self.picked} {how}")
        return "\n".join(lines)


__all__ = ["ParetoFront", "ParetoResult", "ParetoState", "PlacementObjectives", "crowding", "dominates", "front_of", "hypervolume",
           "nondominated", "nondominated_ranks", "pareto_program", "pick", "run_pareto", "select"]
