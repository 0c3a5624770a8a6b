"""DeViGrasp-Bench metrics (DESIGN §6), per episode and aggregated.

- SR: successful episodes / episodes, in percent.
- AES: mean episode length in high-level steps over all episodes.
- ASTS: mean length over successful episodes (``None`` when there is none).
- AS-L1: mean over episodes of the per-episode mean ‖a_t − a_{t−1}‖₁ of consecutive
  normalized actions (``as_l1``).

An *errored* episode (the episode function raised, its worker died, or it returned
something unusable) is recorded with ``"error": true``. It counts as a failure in SR and in
``episodes``; its length and actions are unknown, so AES and AS-L1 leave it out. Aggregates
pool the episodes of all seeds (equal to the mean of per-seed means when seeds have equal
episode counts, as the runner makes them).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

CELL_FIELDS = ("policy", "level", "terrain", "objects")
"""A summary row is one (policy, level, terrain, objects) cell, pooled over seeds."""

SUMMARY_FIELDS = ("policy", "level", "terrain", "objects", "episodes", "SR", "AES", "ASTS", "AS_L1")
"""Keys of a ``summary.json`` row, in order (DESIGN §8)."""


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


def aggregate(records: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """``episodes``, ``errors``, ``SR`` [%], ``AES``, ``ASTS`` and ``AS_L1`` of some episode records.

    Every value is ``None`` where there is nothing to average (no episode, no success, only
    errored episodes).
    """
    recs = list(records)
    ok = [r for r in recs if not r.get("error")]
    wins = [r for r in ok if r["success"]]
    l1 = [r["as_l1"] for r in ok if r.get("as_l1") is not None]
    return {
        "episodes": len(recs),
        "errors": len(recs) - len(ok),
        "SR": 100.0 * len(wins) / len(recs) if recs else None,
        "AES": float(np.mean([r["steps"] for r in ok])) if ok else None,
        "ASTS": float(np.mean([r["steps"] for r in wins])) if wins else None,
        "AS_L1": float(np.mean(l1)) if l1 else None,
    }


def group(records: Iterable[Mapping[str, Any]], fields: Sequence[str]) -> dict[tuple, list[Mapping[str, Any]]]:
    """Records grouped by the values of ``fields``, groups in first-seen order."""
    out: dict[tuple, list[Mapping[str, Any]]] = {}
    for r in records:
        out.setdefault(tuple(r[f] for f in fields), []).append(r)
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
        rows.append({**dict(zip(CELL_FIELDS, cell)), **{k: agg[k] for k in SUMMARY_FIELDS[4:]}})
    return rows


def cell_errors(records: Iterable[Mapping[str, Any]]) -> dict[tuple, int]:
    """Errored episodes per (policy, level, terrain, objects) cell, cells with none left out."""
    out: dict[tuple, int] = {}
    for r in records:
        if r.get("error"):
            cell = tuple(r[f] for f in CELL_FIELDS)
            out[cell] = out.get(cell, 0) + 1
    return out


def _sort_key(cell: tuple, order: Mapping[str, Sequence[str]]) -> tuple:
    key = []
    for f, v in zip(CELL_FIELDS, cell):
        pref = list(order.get(f, ()))
        key.append((pref.index(v) if v in pref else len(pref), str(v)))
    return tuple(key)
