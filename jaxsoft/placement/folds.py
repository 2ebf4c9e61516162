"""Folded tables cached on disk beside their workspace tables.

Folding a table for a task (:func:`jaxsoft.placement.objective.fold_bin_scores`: Algorithm 5's
neighbour rings and load check, plus the task's bin terms, one score per bin) costs 4-30 s
for the shipped robots on a 2-core CPU, far more than the GA itself. What a fold depends on
is small and explicit: the table's contents, the load per arm, the penalty, the centre rule
and the bin terms. So the fold is stored once beside the table
(:func:`jaxsoft.tables.store.save_derived`, keyed by a hash of exactly those and tied to the
table's checksum, so a rebuilt table never reads a stale fold), and a later process reads
it back in a fraction of a second without loading the table at all.

Only the bins that differ from "penalty, PENALTY" are stored (a quarter of Kaa's 38.8 M
bins): a bit mask of them, their scores and their statuses. The scores read back are
bit-identical to a fresh fold.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from jaxsoft.placement.objective import FoldedTable
from jaxsoft.placement.status import PoseStatus
from jaxsoft.tables.spec import TableSpec

log = logging.getLogger(__name__)

KIND = "fold"
FOLD_VERSION = 1  # bump when the folding rule changes: old folds are then never read


def disk_key(weight_per_arm_n: float, penalty: float, center_rule: str, terms: tuple) -> dict:
    """What a fold depends on besides the table (plain JSON data): the derived file's key."""
    return {"fold_version": FOLD_VERSION, "weight_per_arm_n": float(weight_per_arm_n), "penalty": float(penalty),
            "center_rule": str(center_rule), "terms": [repr(t) for t in terms]}


def pack(f: FoldedTable, penalty: float) -> tuple[dict[str, np.ndarray], dict]:
    """(arrays, meta) of a folded table: the mask of bins that are not (penalty, PENALTY),
    packed to bits, and their scores and statuses."""
    score, status = np.asarray(f.score, np.float32), np.asarray(f.status, np.int8)
    mask = (score != np.float32(penalty)) | (status != PoseStatus.PENALTY)
    arrays = {"mask_bits": np.packbits(mask), "score": score[mask], "status": status[mask]}
    meta = {"size": int(score.size), "spec": f.spec.to_dict(), "w_scale": f.w_scale,
            "weight_per_arm_n": f.weight_per_arm_n, "penalty": float(penalty)}
    return arrays, meta


def unpack(arrays: dict[str, np.ndarray], meta: dict) -> FoldedTable:
    """Inverse of :func:`pack` (dense (size,) score and status)."""
    size = int(meta["size"])
    mask = np.unpackbits(arrays["mask_bits"], count=size).view(bool)
    score = np.full(size, np.float32(meta["penalty"]), np.float32)
    status = np.full(size, np.int8(PoseStatus.PENALTY), np.int8)
    score[mask] = arrays["score"]
    status[mask] = arrays["status"]
    return FoldedTable(score, status, TableSpec.from_dict(meta["spec"]), float(meta["w_scale"]),
                       float(meta["weight_per_arm_n"]))


def load_fold(table_path, key: dict) -> FoldedTable | None:
    """The fold cached beside the table at ``table_path`` for ``key`` (:func:`disk_key`),
    or None (none cached, stale or damaged)."""
    from jaxsoft.tables.store import load_derived

    hit = load_derived(table_path, KIND, key)
    if hit is None:
        return None
    arrays, meta = hit
    try:
        return unpack(arrays, meta)
    except (KeyError, ValueError, TypeError) as exc:
        log.warning("ignoring a damaged fold cache beside %s: %s", table_path, exc)
        return None


def save_fold(table_path, key: dict, folded: FoldedTable) -> Path | None:
    """Cache ``folded`` beside the table at ``table_path``; None when there is no table
    there (e.g. a table built in memory). A cache that cannot be written is logged only:
    it costs the next run a fold, nothing else."""
    from jaxsoft.tables.store import save_derived

    arrays, meta = pack(folded, key["penalty"])
    try:
        return save_derived(table_path, KIND, key, arrays, meta)
    except OSError as exc:
        log.warning("could not cache the folded table beside %s: %s", table_path, exc)
        return None


__all__ = ["disk_key", "load_fold", "pack", "save_fold", "unpack"]
