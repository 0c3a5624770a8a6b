"""DeViGrasp-Bench metrics (DESIGN §6), per episode and aggregated.

- SR: successful episodes / episodes, in percent, with its 95 % Wilson score interval
  (``SR_lo``, ``SR_hi``, in percent; ``wilson``): 21 of 30 is 70.0 [52.1, 83.3].
- AES: mean episode length in high-level steps over all episodes.
- ASTS: mean length over successful episodes (``None`` when there is none).
- AS-L1: mean over episodes of the per-episode mean ‖a_t − a_{t−1}‖₁ of consecutive
  normalized actions (``as_l1``).
- OSSR (DQ-Net): episodes that succeed one-shot, in percent of all: once the end-effector
  has come within 0.3 m of the object, going farther than 0.5 m from it again makes an
  episode not one-shot (``bench.pose.OneShotTracker``; records' ``one_shot``).
- Pose error (estimator policies, ``bench.pose``): ``pose_err_mm`` and ``yaw_err_deg``, the
  median over the episodes that committed to a pose of the error of the pose committed to
  at the first final advance (yaw modulo the object's symmetry); ``pose_err_approach_mm``,
  the median of the episodes' mean position error over the approach. ``None`` where no
  episode has it (policies that report no estimate; records older than these keys).

An *errored* episode (the episode function raised, its worker died, or it returned
something unusable) is recorded with ``"error": true``. It counts as a failure in SR and in
``episodes``; its length and actions are unknown, so AES and AS-L1 leave it out. Aggregates
pool the episodes of all seeds (equal to the mean of per-seed means when seeds have equal
episode counts, as the runner makes them).

Two policies run on the same seeds meet the same episodes (the same object, placement and
degradation draws: ``episode_seed`` does not depend on the policy), so they can be compared
episode by episode (``paired``): which episodes one wins and the other loses, an exact
two-sided sign test on those, and which is faster where both succeed.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

CELL_FIELDS = ("policy", "level", "terrain", "objects", "motion")
"""A summary row is one (policy, level, terrain, objects, motion) cell, pooled over seeds."""

DEFAULTS = {"motion": "static"}
"""Values of cell fields that records written before the field existed leave out."""

SUMMARY_FIELDS = ("policy", "level", "terrain", "objects", "motion", "episodes", "SR", "SR_lo", "SR_hi", "AES", "ASTS", "AS_L1",
                  "OSSR", "pose_err_mm", "yaw_err_deg", "pose_err_approach_mm", "table_in_robot")
"""Keys of a ``summary.json`` row, in order (DESIGN §8)."""

TABLE_IN_ROBOT_M = 0.10
"""[m] a moving table that reached this deep into the robot (records' ``extra.table_overlap_m``)
counts in ``table_in_robot``: deeper than a contact's few centimetres or the front feet
standing at the face of a table that passes through the robot."""

POSE_METRICS = ("pose_err_mm", "yaw_err_deg", "pose_err_approach_mm")
"""Summary keys that are the median of the episode record's key of the same name."""


def as_l1(actions: np.ndarray | Sequence[Sequence[float]]) -> float:
    """Mean L1 norm of the change between consecutive normalized actions.

    actions: (T, D) actions normalized to [-1, 1] (a 1-D array is T scalar actions).
    Returns ``mean_t ‖a_t − a_{t−1}‖₁`` over t = 1 … T−1, and 0 for T < 2 (no change to
    measure). Raises ``ValueError`` for non-finite actions or more than two dimensions.
    """
    a = np.asarray(actions, dtype=float)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2:
        raise ValueError(f"actions must be (T, D), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError("actions contain NaN or inf")
    if a.shape[0] < 2:
        return 0.0
    return float(np.abs(np.diff(a, axis=0)).sum(axis=1).mean())


Z95 = 1.959963984540054
"""The standard normal's 97.5 % quantile: a two-sided 95 % interval."""


def wilson(successes: int, n: int, z: float = Z95) -> tuple[float, float] | tuple[None, None]:
    """The Wilson score interval of a binomial proportion, in percent: ``(lo, hi)``.

    Unlike the normal approximation it stays inside [0, 100] and is not empty at 0 or n
    successes (0 of 10: [0, 27.8]). ``(None, None)`` for ``n == 0``; ``ValueError`` unless
    ``0 <= successes <= n``.
    """
    if not 0 <= successes <= n:
        raise ValueError(f"successes must be in [0, n={n}], got {successes}")
    if n == 0:
        return None, None
    p, z2 = successes / n, z * z
    center = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z / (1 + z2 / n) * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    lo = 0.0 if successes == 0 else 100.0 * (center - half)
    return lo, 100.0 if successes == n else 100.0 * (center + half)


def aggregate(records: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """``episodes``, ``errors``, ``SR`` [%] and its 95 % Wilson interval ``SR_lo``, ``SR_hi``, ``AES``, ``ASTS``, ``AS_L1``, ``OSSR`` [%] and the medians
    ``POSE_METRICS`` of some episode records.

    Every value is ``None`` where there is nothing to average (no episode, no success, only
    errored episodes, no episode with a pose error).
    """
    recs = list(records)
    ok = [r for r in recs if not r.get("error")]
    wins = [r for r in ok if r["success"]]
    l1 = [r["as_l1"] for r in ok if r.get("as_l1") is not None]
    lo, hi = wilson(len(wins), len(recs))
    return {
        "episodes": len(recs),
        "errors": len(recs) - len(ok),
        "SR": 100.0 * len(wins) / len(recs) if recs else None,
        "SR_lo": lo,
        "SR_hi": hi,
        "AES": float(np.mean([r["steps"] for r in ok])) if ok else None,
        "ASTS": float(np.mean([r["steps"] for r in wins])) if wins else None,
        "AS_L1": float(np.mean(l1)) if l1 else None,
        "OSSR": _ossr(recs),
        **{k: _median(r.get(k) for r in ok) for k in POSE_METRICS},
        "table_in_robot": _table_in_robot(ok),
    }


def _table_in_robot(recs: Sequence[Mapping[str, Any]]) -> float | None:
    """Episodes in which a moving table reached ``TABLE_IN_ROBOT_M`` or deeper into the robot
    (one that passes through it: ``WorldConfig.table_collides`` off), in percent of those that
    measured it; ``None`` when none did (still tables, records older than the key)."""
    depths = [(r.get("extra") or {}).get("table_overlap_m") for r in recs]
    depths = [d for d in depths if d is not None]
    if not depths:
        return None
    return 100.0 * sum(d >= TABLE_IN_ROBOT_M for d in depths) / len(depths)


def _ossr(recs: Sequence[Mapping[str, Any]]) -> float | None:
    """One-shot successes in percent of all episodes (an errored one is not one-shot);
    ``None`` when no episode tracked it (records older than the key)."""
    if not recs or all(r.get("one_shot") is None and not r.get("error") for r in recs):
        return None
    return 100.0 * sum(bool(r.get("one_shot")) for r in recs) / len(recs)


def _median(values: Iterable[Any]) -> float | None:
    got = [float(v) for v in values if v is not None]
    return float(np.median(got)) if got else None


def field_value(record: Mapping[str, Any], name: str) -> Any:
    """A record's value of a cell field (``DEFAULTS`` where an older record lacks it)."""
    return record[name] if name in record or name not in DEFAULTS else DEFAULTS[name]


def group(records: Iterable[Mapping[str, Any]], fields: Sequence[str]) -> dict[tuple, list[Mapping[str, Any]]]:
    """Records grouped by the values of ``fields``, groups in first-seen order."""
    out: dict[tuple, list[Mapping[str, Any]]] = {}
    for r in records:
        out.setdefault(tuple(field_value(r, f) for f in fields), []).append(r)
    return out


def summarize(records: Iterable[Mapping[str, Any]], order: Mapping[str, Sequence[str]] | None = None
              ) -> list[dict[str, Any]]:
    """One ``summary.json`` row per (policy, level, terrain, objects) cell.

    order: optional preferred order of values per cell field (e.g. ``{"level": LEVELS}``);
    values not listed sort after, alphabetically. The internal ``errors`` count is dropped
    (DESIGN §8 fixes the row's keys); ``cell_errors`` gives it.
    """
    groups = group(records, CELL_FIELDS)
    rows = []
    for cell in sorted(groups, key=lambda c: _sort_key(c, order or {})):
        agg = aggregate(groups[cell])
        rows.append({**dict(zip(CELL_FIELDS, cell)), **{k: agg[k] for k in SUMMARY_FIELDS[len(CELL_FIELDS):]}})
    return rows


def cell_errors(records: Iterable[Mapping[str, Any]]) -> dict[tuple, int]:
    """Errored episodes per (policy, level, terrain, objects, motion) cell, cells with none left out."""
    out: dict[tuple, int] = {}
    for r in records:
        if r.get("error"):
            cell = tuple(field_value(r, f) for f in CELL_FIELDS)
            out[cell] = out.get(cell, 0) + 1
    return out


EPISODE_FIELDS = ("level", "terrain", "objects", "motion", "seed", "index")
"""One benchmark episode, whichever policy ran it (with ``episode_seed`` and ``object`` as checks)."""


def sign_test(wins: int, losses: int) -> float:
    """Exact two-sided sign test: the probability, under a fair coin, of a split of
    ``wins + losses`` trials at least as uneven as the one seen (1.0 for no trials)."""
    if wins < 0 or losses < 0:
        raise ValueError(f"wins and losses must be >= 0, got {wins}, {losses}")
    n, k = wins + losses, min(wins, losses)
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0 ** n
    return min(1.0, 2.0 * tail)


def paired(records: Iterable[Mapping[str, Any]], policy: str, baseline: str) -> dict[str, Any]:
    """``policy`` against ``baseline`` on the episodes both ran (``EPISODE_FIELDS``).

    Returns ``episodes`` (shared), ``SR`` and ``baseline_SR`` [%] on them (``SR_ci`` and
    ``baseline_SR_ci``: their ``wilson`` intervals), ``won`` (episodes
    ``policy`` succeeds in and ``baseline`` fails), ``lost`` (the reverse), ``p`` (``sign_test``
    of won against lost), ``both`` (episodes both succeed in), ``faster`` and ``slower`` (of
    those, where ``policy`` takes fewer or more steps), ``steps`` and ``baseline_steps`` (their
    median lengths, ``None`` without such an episode) and ``keys`` (the shared episodes, sorted).
    An errored episode is a failure, as in SR. Raises ``ValueError`` where the two records of
    an episode name different objects or episode seeds (results of different benchmark
    versions merged into one folder).
    """
    runs: dict[str, dict[tuple, Mapping[str, Any]]] = {policy: {}, baseline: {}}
    for r in records:
        if r["policy"] in runs:
            runs[r["policy"]][tuple(field_value(r, f) for f in EPISODE_FIELDS)] = r
    keys = sorted(set(runs[policy]) & set(runs[baseline]), key=lambda k: tuple(map(str, k)))
    wins_a = wins_b = won = lost = faster = slower = 0
    both: list[tuple[int, int]] = []
    for k in keys:
        a, b = runs[policy][k], runs[baseline][k]
        for f in ("object", "episode_seed"):
            if f in a and f in b and a[f] != b[f]:
                raise ValueError(f"episode {dict(zip(EPISODE_FIELDS, k))}: {policy} ran {f} {a[f]!r}, "
                                 f"{baseline} ran {b[f]!r}; the records are not of the same episodes")
        sa, sb = bool(a["success"]) and not a.get("error"), bool(b["success"]) and not b.get("error")
        wins_a, wins_b = wins_a + sa, wins_b + sb
        won += sa and not sb
        lost += sb and not sa
        if sa and sb:
            both.append((a["steps"], b["steps"]))
            faster += a["steps"] < b["steps"]
            slower += a["steps"] > b["steps"]
    n = len(keys)
    return {
        "policy": policy, "baseline": baseline, "episodes": n,
        "SR": 100.0 * wins_a / n if n else None, "baseline_SR": 100.0 * wins_b / n if n else None,
        "SR_ci": wilson(wins_a, n), "baseline_SR_ci": wilson(wins_b, n),
        "won": won, "lost": lost, "p": sign_test(won, lost),
        "both": len(both), "faster": faster, "slower": slower,
        "steps": float(np.median([x for x, _ in both])) if both else None,
        "baseline_steps": float(np.median([y for _, y in both])) if both else None,
        "keys": keys,
    }


def _sort_key(cell: tuple, order: Mapping[str, Sequence[str]]) -> tuple:
    key = []
    for f, v in zip(CELL_FIELDS, cell):
        pref = list(order.get(f, ()))
        key.append((pref.index(v) if v in pref else len(pref), str(v)))
    return tuple(key)
