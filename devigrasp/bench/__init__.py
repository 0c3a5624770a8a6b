"""DeViGrasp-Bench runner: episodes in, the paper's tables out.

The episode function (``devigrasp.bench.episode:run_episode``, signature
``run_episode(spec: EpisodeSpec) -> EpisodeResult``); this package plans the episode grid,
runs it serially, on a process pool or on Ray, stores each finished episode durably in
``DIR/episodes.jsonl`` (resumable after any crash), and writes ``summary.json``,
``summary.csv``, ``table.md`` and plots (DESIGN §6–§8). From Python::

    from devigrasp.bench import BenchConfig, run_bench

    cfg = BenchConfig(policies="raw,thm", levels="easy,hard", episodes=20, seeds=(0, 1, 2))
    outcome = run_bench(cfg, "outputs/bench", workers=2)
    outcome.rows  # summary.json rows

On the command line: ``devigrasp bench --policy raw,thm --level easy,hard --episodes 20
--seeds 0,1,2 --out outputs/bench --workers 2`` and ``devigrasp report outputs/bench``.
"""

from .metrics import SUMMARY_FIELDS, aggregate, as_l1, summarize
from .runner import BenchConfig, BenchOutcome, execute, load_episode_fn, plan_episodes, run_bench
from .spec import (
    CLASSICAL_POLICIES,
    DEFAULT_EPISODE_FN,
    LEARNED_POLICIES,
    BenchConfigError,
    BenchError,
    EpisodeFunctionError,
    EpisodeResult,
    EpisodeSpec,
    episode_key,
    episode_seed,
    valid_levels,
    valid_terrains,
)
from .store import ResultStore, read_records

__all__ = [
    "CLASSICAL_POLICIES",
    "DEFAULT_EPISODE_FN",
    "LEARNED_POLICIES",
    "SUMMARY_FIELDS",
    "BenchConfig",
    "BenchConfigError",
    "BenchError",
    "BenchOutcome",
    "EpisodeFunctionError",
    "EpisodeResult",
    "EpisodeSpec",
    "ResultStore",
    "aggregate",
    "as_l1",
    "episode_key",
    "episode_seed",
    "execute",
    "load_episode_fn",
    "plan_episodes",
    "read_records",
    "run_bench",
    "summarize",
    "valid_levels",
    "valid_terrains",
]
