"""``devigrasp bench --suite paper|quick``: every cell of the paper's tables into one results folder.

A suite is a list of ``SuiteGroup`` (one per table; ``suite_plan``), each a grid that becomes
one ``BenchConfig``. ``run_suite`` runs them in turn into the same folder, so it resumes like
any bench (finished episodes are skipped), then writes the report with ``tables.tex``:

- ``table2``: every classical estimator and the shipped learned policies × the levels
  ``none``…``hard``, flat terrain, seen objects (the paper's Table 2).
- ``table3``: the ablation rows (``report.ABLATION_ROWS``) with a shipped checkpoint, at
  ``difficult`` (Table 3; the levels table's ``student`` is its full row too).
- ``table4``: Table 2's policies on the rough, slope and stairs terrains at ``difficult``
  (Table 4; flat ground comes from Table 2).
- ``unseen``: Table 2's policies on the unseen objects at ``difficult`` (the paper's figure).
- ``table5``: Table 2's policies on the moving tables ``dq1`` and ``dq2`` at ``none`` and
  ``difficult``, flat ground (Table 5: DQ-Bench's GSR and OSSR).

The learned policies (and so ``table3``) need torch, the ``learn`` extra; without it the suite
runs the classical rows only. ``paper`` runs ``SUITES["paper"]`` episodes per cell and seed
on its seeds, ``quick`` the same cells at 2 episodes and one seed, a smoke run; ``--episodes``
and ``--seeds`` override both.
"""

from __future__ import annotations

import importlib.util
import os
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from .checkpoints import default_checkpoint
from .report import ABLATION_ROWS
from .spec import CLASSICAL_POLICIES, DEFAULT_EPISODE_FN, DEFAULT_MAX_STEPS, LEARNED_POLICIES, BenchConfigError, tma_ready

LEVELS = ("none", "easy", "medium", "difficult", "hard")
"""Table 2's columns: no degradation and the paper's four levels."""

HARD_LEVEL = "difficult"
"""The level of the paper's ablation, terrain and unseen-object studies."""

TERRAINS = ("rough", "slope", "stairs")
"""Table 4's terrains beside flat ground (the paper's R. Flat, R. Slope, R. Stairs; shown as Rough, Slope, Stairs)."""

MOTIONS = ("dq1", "dq2")
MOTION_LEVELS = ("none", "difficult")
"""Table 5's moving tables (``devigrasp.sim.motion``) and the levels they run at."""


@dataclass(frozen=True)
class Suite:
    """Episodes per cell and seed, and the seeds, of a suite."""

    episodes: int
    seeds: tuple[int, ...]


SUITES = {"paper": Suite(episodes=10, seeds=(160, 161, 162)), "quick": Suite(episodes=2, seeds=(0,))}
"""The suites: the same cells; ``paper`` at 30 episodes a cell on the seeds of the run in
``docs/results/paper/`` (no tuning and no checkpoint choice used them), ``quick`` at 2."""


@dataclass(frozen=True)
class SuiteGroup:
    """One table's cells: the grid of a ``BenchConfig`` less its episode counts."""

    name: str
    title: str
    policies: tuple[str, ...]
    levels: tuple[str, ...]
    terrains: tuple[str, ...] = ("flat",)
    objects: str = "seen"
    motions: tuple[str, ...] = ("static",)

    def cells(self) -> list[tuple[str, str, str, str, str]]:
        """``(policy, level, terrain, objects, motion)`` of every cell, in the run's order."""
        return [(p, lvl, t, self.objects, m) for t in self.terrains for m in self.motions
                for p in self.policies for lvl in self.levels]

    def config(self, episodes: int, seeds: Sequence[int], **settings: Any):
        """The group's ``BenchConfig``; settings: its other fields (``max_steps``,
        ``checkpoints`` of any policy: those of the group's policies are kept)."""
        from .runner import BenchConfig  # noqa: PLC0415

        checkpoints = {p: c for p, c in dict(settings.pop("checkpoints", None) or {}).items() if p in self.policies}
        return BenchConfig(policies=self.policies, levels=self.levels, terrains=self.terrains, objects=self.objects,
                           motions=self.motions, episodes=episodes, seeds=tuple(seeds), checkpoints=checkpoints,
                           **settings)


def learned_available() -> bool:
    """The learned policies can run here: torch is importable."""
    return importlib.util.find_spec("torch") is not None


def ablation_policies() -> tuple[str, ...]:
    """Table 3's rows that have a shipped checkpoint (``checkpoints.default_checkpoint``)."""
    return tuple(p for p in ABLATION_ROWS if default_checkpoint(p) is not None)


def suite_plan(name: str, learned: bool | None = None) -> list[SuiteGroup]:
    """The groups of suite ``name`` (``SUITES``). learned: include the learned policies and
    Table 3 (default: when torch is importable)."""
    if name not in SUITES:
        raise BenchConfigError(f"unknown suite {name!r}; valid suites: {', '.join(SUITES)}")
    learned = learned_available() if learned is None else learned
    classical = tuple(p for p in CLASSICAL_POLICIES if p != "tma" or tma_ready())
    policies = classical + (LEARNED_POLICIES if learned else ())
    groups = [SuiteGroup("table2", "Table 2: visual degradation levels", policies, LEVELS)]
    if learned and ablation_policies():
        groups.append(SuiteGroup("table3", "Table 3: ablation", ablation_policies(), (HARD_LEVEL,)))
    groups += [
        SuiteGroup("table4", "Table 4: complex terrains", policies, (HARD_LEVEL,), terrains=TERRAINS),
        SuiteGroup("unseen", "unseen objects", policies, (HARD_LEVEL,), objects="unseen"),
        SuiteGroup("table5", "Table 5: moving tables", policies, MOTION_LEVELS, motions=MOTIONS),
    ]
    return groups


def suite_configs(name: str, *, episodes: int | None = None, seeds: Sequence[int] | None = None,
                  learned: bool | None = None, **settings: Any) -> list[tuple[SuiteGroup, Any]]:
    """Each group of suite ``name`` with its ``BenchConfig``, all validated before any runs.
    episodes, seeds: the suite's (``SUITES``) unless given. settings: other ``BenchConfig``
    fields (``max_steps``, ``checkpoints``, ``videos``, ``episode_fn``)."""
    groups = suite_plan(name, learned)
    ran = {p for g in groups for p in g.policies}
    stray = sorted(set(settings.get("checkpoints") or {}) - ran)
    if stray:
        raise BenchConfigError(f"--checkpoint given for {', '.join(stray)}, which suite {name!r} does not run; "
                               f"its policies: {', '.join(p for p in dict.fromkeys(q for g in groups for q in g.policies))}")
    suite = SUITES[name]
    episodes = suite.episodes if episodes is None else episodes
    seeds = suite.seeds if seeds is None else tuple(seeds)
    return [(g, g.config(episodes, seeds, **settings)) for g in groups]


def run_suite(name: str, out: str | os.PathLike, *, episodes: int | None = None, seeds: Sequence[int] | None = None,
              learned: bool | None = None, checkpoints: Mapping[str, str] | None = None,
              max_steps: int = DEFAULT_MAX_STEPS, videos: int = 0, episode_fn: str = DEFAULT_EPISODE_FN,
              workers: int = 1, ray: str | None = None, quiet: bool = False, failure_videos: int = 0) -> list:
    """Run suite ``name`` into ``out`` (``runner.run_bench`` per group, resumable) and write
    the report with ``tables.tex``; returns each group's ``BenchOutcome``."""
    from .report import write_report  # noqa: PLC0415
    from .runner import run_bench  # noqa: PLC0415

    if learned is None and not learned_available() and not quiet:
        print("torch is not installed: the suite runs the classical policies only, without the learned "
              "ones and Table 3 (pip install -e '.[learn]')", file=sys.stderr)
    plan = suite_configs(name, episodes=episodes, seeds=seeds, learned=learned, checkpoints=checkpoints,
                         max_steps=max_steps, videos=videos, episode_fn=episode_fn)
    outcomes = []
    for i, (group, config) in enumerate(plan):
        if not quiet:
            n = len(group.cells()) * config.episodes * len(config.seeds)
            print(f"suite {name} [{i + 1}/{len(plan)}] {group.title}: {len(group.cells())} cells, {n} episodes",
                  file=sys.stderr)
        outcomes.append(run_bench(config, out, workers=workers, ray=ray, quiet=quiet, report=False,
                                  failure_videos=failure_videos))
    write_report(out, quiet=True, latex=True)
    return outcomes
