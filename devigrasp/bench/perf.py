"""``bench.*`` entries of ``devigrasp perf``, and the runner's parallel speed-up measurement.

- ``bench.store_append_us``: one durable append to ``episodes.jsonl`` (write, flush, fsync).
- ``bench.summary_ms``: summary rows and ``table.md`` of 1,000 episodes.
- ``bench.report_ms``: the whole ``devigrasp report`` of 1,000 episodes, PNGs included.
- ``bench.pool_overhead_ms``: start two worker processes, run 4 instant episodes, stop them.
- ``bench.high_level_step_ms`` (one high-level step of the real task) comes from the ``task``
  suite of ``devigrasp perf`` (``devigrasp.cli.perf.task_benchmarks``).

``python -m devigrasp.bench.perf --speedup [--workers 2 --episodes 16 --work 2500]`` times a
fixed set of CPU-bound synthetic episodes (``busy_episode``, ~0.3 s each here) serially and
on the pool, and prints both wall times and their ratio.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from .spec import EpisodeResult, EpisodeSpec

BUSY_WORK_ENV = "DEVIGRASP_BUSY_WORK"


def median_ms(fn, repeats: int) -> float:
    """Median wall time of ``fn()`` over ``repeats`` calls [ms]."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(times))


def busy_work(iterations: int) -> float:
    """A fixed amount of single-threaded CPU work (elementwise numpy, no BLAS threads)."""
    x = np.linspace(0.0, 1.0, 20_000)
    for _ in range(iterations):
        x = np.sin(x) + 0.5
    return float(x[0])


def busy_episode(spec: EpisodeSpec) -> EpisodeResult:
    """A synthetic episode: ``$DEVIGRASP_BUSY_WORK`` iterations of ``busy_work`` (default 2500,
    ~0.3 s on the 2-core dev machine), then a seeded outcome."""
    busy_work(int(os.environ.get(BUSY_WORK_ENV, "2500")))
    rng = np.random.default_rng(spec.episode_seed)
    success = bool(rng.random() < 0.5)
    return EpisodeResult(success=success, steps=int(rng.integers(20, spec.max_steps)),
                         failure_reason=None if success else "timeout", as_l1=float(rng.random()))


def instant_episode(spec: EpisodeSpec) -> EpisodeResult:
    return EpisodeResult(success=True, steps=1, as_l1=0.0)


def synthetic_records(n: int = 1000, seed: int = 0) -> list[dict]:
    """``n`` episode records over 3 policies × 4 levels × 2 seeds, for timing the report."""
    rng = np.random.default_rng(seed)
    policies, levels = ("raw", "ema", "thm"), ("easy", "medium", "difficult", "hard")
    out = []
    for i in range(n):
        p, lv, s = policies[i % 3], levels[(i // 3) % 4], (i // 12) % 2
        ok = bool(rng.random() < 0.5)
        out.append({"key": f"{p}|{lv}|flat|seen|{s}|{i}", "policy": p, "level": lv, "terrain": "flat",
                    "objects": "seen", "object": f"obj_{i % 7}", "category": "box", "split": "seen", "seed": s,
                    "index": i, "success": ok, "steps": int(rng.integers(20, 150)),
                    "failure_reason": None if ok else str(rng.choice(["timeout", "fell"])),
                    "as_l1": float(rng.random()), "wall_time_s": 0.0, "error": False})
    return out


def run_benchmarks(repeats: int = 50) -> dict[str, float]:
    from .metrics import cell_errors, summarize  # noqa: PLC0415
    from .report import render_table, write_report  # noqa: PLC0415
    from .runner import BenchConfig, plan_episodes, run_specs  # noqa: PLC0415
    from .store import EPISODES_FILE, ResultStore  # noqa: PLC0415

    out: dict[str, float] = {}
    records = synthetic_records(1000)
    tmp = Path(tempfile.mkdtemp(prefix="devigrasp-bench-perf-"))
    try:
        with ResultStore(tmp / "append") as store:
            it = iter(records * (1 + 10 * repeats // len(records)))
            counter = iter(range(10**9))
            out["bench.store_append_us"] = 1e3 * median_ms(
                lambda: store.append({**next(it), "key": str(next(counter))}), 10 * repeats)
        out["bench.summary_ms"] = median_ms(lambda: render_table(summarize(records), cell_errors(records)),
                                             max(3, repeats // 5))
        (tmp / "report").mkdir()
        (tmp / "report" / EPISODES_FILE).write_text("".join(json.dumps(r) + "\n" for r in records))
        out["bench.report_ms"] = median_ms(lambda: write_report(tmp / "report", quiet=True), 3)
        cfg = BenchConfig(policies="raw", levels="easy", episodes=4, episode_fn=f"{__name__}:instant_episode")
        tasks = plan_episodes(cfg)
        out["bench.pool_overhead_ms"] = median_ms(lambda: run_specs(tasks, cfg.episode_fn, workers=2), 3)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


def measure_speedup(workers: int = 2, episodes: int = 16, work: int = 2500, repeats: int = 1) -> dict[str, float]:
    """Wall times [s] of ``episodes`` busy episodes serially and on ``workers`` processes
    (start-up and shut-down included), medians over ``repeats``, and their ratio."""
    from .runner import BenchConfig, plan_episodes, run_specs  # noqa: PLC0415

    os.environ[BUSY_WORK_ENV] = str(work)  # inherited by the workers
    cfg = BenchConfig(policies="raw", levels="easy", episodes=episodes, episode_fn=f"{__name__}:busy_episode")
    tasks = plan_episodes(cfg)
    serial, pooled = [], []
    for _ in range(repeats):
        for n, bucket in ((1, serial), (workers, pooled)):
            t0 = time.perf_counter()
            run_specs(tasks, cfg.episode_fn, workers=n)
            bucket.append(time.perf_counter() - t0)
    s, p = float(np.median(serial)), float(np.median(pooled))
    return {"serial_s": s, "pool_s": p, "ratio": p / s, "workers": workers, "episodes": episodes,
            "serial_runs_s": serial, "pool_runs_s": pooled}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m devigrasp.bench.perf", description=__doc__.splitlines()[0])
    parser.add_argument("--speedup", action="store_true", help="measure serial vs pool wall time")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--episodes", type=int, default=16)
    parser.add_argument("--work", type=int, default=2500, help="busy_work iterations per episode")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    result = (measure_speedup(args.workers, args.episodes, args.work, args.repeats) if args.speedup
              else run_benchmarks())
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
