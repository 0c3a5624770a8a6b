"""``devigrasp bench`` and ``devigrasp report``: namespaces with ``add_arguments(parser)`` and
``main(args) -> int`` wired by ``devigrasp.cli``. Nothing here parses ``sys.argv``."""

from __future__ import annotations

import argparse
import sys
import types
from pathlib import Path

from .spec import (
    CLASSICAL_POLICIES,
    DEFAULT_EPISODE_FN,
    DEFAULT_MAX_STEPS,
    LEARNED_POLICIES,
    BenchConfigError,
    BenchError,
    is_learned,
    split_levels,
)


def parse_checkpoints(value: str | None, policies: list[str]) -> dict[str, str]:
    """``PATH`` (every learned policy of the run) or ``policy=PATH[,policy=PATH…]``."""
    if not value:
        return {}
    if "=" not in value:
        return {p: value for p in policies if is_learned(p)}
    out = {}
    for item in value.split(","):
        name, sep, path = item.partition("=")
        if not sep or not name.strip() or not path.strip():
            raise BenchConfigError(f"--checkpoint takes PATH or POLICY=PATH[,POLICY=PATH…], got {item!r}")
        out[name.strip()] = path.strip()
    return out


def _csv(value: str) -> list[str]:
    return [v.strip() for v in value.split(",") if v.strip()]


EPISODES, SEEDS = 10, ["0"]
"""``devigrasp bench``'s episodes per cell and seed, and seeds, without --episodes, --seeds or --suite."""

GRID_FLAGS = ("policy", "level", "terrain", "motion", "objects")
"""The flags that give the grid, which ``--suite`` sets itself."""


# ---------------------------------------------------------------------------- devigrasp bench


def _bench_add(parser: argparse.ArgumentParser) -> None:
    from .spec import _FALLBACK_LEVELS, valid_terrains  # noqa: PLC0415 - perception is slow to import

    policies = ", ".join(CLASSICAL_POLICIES + LEARNED_POLICIES) + ", teacher-<estimator>, student-<variant>, student-ga-<variant>"
    g = parser.add_argument_group("episodes (one per policy × level × terrain × seed × index)")
    g.add_argument("--policy", type=_csv, default=["thm"], metavar="P[,P…]", help=f"{policies} (default thm)")
    g.add_argument("--level", type=split_levels, default=["difficult"], metavar="L[,L…]",
                   help=f"{', '.join(_FALLBACK_LEVELS)} (default difficult), or a custom level "
                        "'depth=0.3,dropout=0.35,occ_p=0.3,occ_s=0.5,jitter=0.04,clip=0.07' (keys left "
                        "out are off; may start from a level: 'difficult,jitter=0'; several: separate "
                        "them with ';')")
    g.add_argument("--terrain", type=_csv, default=["flat"], metavar="T[,T…]",
                   help=f"{', '.join(valid_terrains())} (default flat)")
    g.add_argument("--motion", type=_csv, default=["static"], metavar="M[,M…]",
                   help="table motion: static, dq1 (sideways up to 0.15 m/s, half the episodes turning), "
                        "dq2 (0.15-0.30 m/s) (default static; moving tables need flat or rough ground)")
    g.add_argument("--objects", default="seen", metavar="seen|unseen|PATH",
                   help="library split, or a .urdf/.obj/.stl file or a directory of them (default seen)")
    g.add_argument("--episodes", type=int, metavar="N",
                   help=f"episodes per cell and seed (default {EPISODES}; with --suite, the suite's)")
    g.add_argument("--seeds", type=_csv, metavar="S[,S…]",
                   help=f"seeds (default {','.join(SEEDS)}; with --suite, the suite's)")
    g.add_argument("--max-steps", type=int, default=DEFAULT_MAX_STEPS,
                   help=f"episode limit in high-level steps (default {DEFAULT_MAX_STEPS})")
    g.add_argument("--checkpoint", metavar="PATH|P=PATH[,…]", help="checkpoint of the learned policies")
    g.add_argument("--episode-fn", default=DEFAULT_EPISODE_FN, metavar="MODULE:FUNCTION",
                   help=f"the episode function (default {DEFAULT_EPISODE_FN})")
    g.add_argument("--suite", choices=("paper", "quick"),
                   help="every cell of the paper's tables instead of a grid given by --policy, --level, --terrain, "
                        "--objects and --motion (paper: 10 episodes × seeds 160,161,162 a cell; quick: 2 × seed 0; "
                        "devigrasp.bench.suite); the report adds tables.tex")
    parser.set_defaults(grid_defaults={k: parser.get_default(k) for k in GRID_FLAGS})
    o = parser.add_argument_group("output and execution")
    o.add_argument("--out", type=Path, default=Path("outputs/bench"), metavar="DIR",
                   help="results folder; a rerun with the same DIR skips finished episodes (default outputs/bench)")
    o.add_argument("--workers", type=int, default=1, metavar="N",
                   help="worker processes (1: in this process; 0: one per CPU; default 1)")
    o.add_argument("--ray", metavar="auto|ADDRESS",
                   help="run episodes as Ray tasks (auto: a running cluster or a local one); needs the ray extra")
    o.add_argument("--videos", type=int, default=0, metavar="K",
                   help="record videos of the first K episodes of each cell, under DIR/videos (default 0)")
    o.add_argument("--video", metavar="failures[:N]",
                   help="then film up to N failed episodes of each cell (default N 3) into DIR/videos by running "
                        "them again from their seed; table.md links them (a rerun films only what is missing)")
    o.add_argument("--quiet", action="store_true", help="no progress bar, no table on stdout")


def _bench_main(args: argparse.Namespace) -> int:
    from .runner import BenchConfig, run_bench  # noqa: PLC0415
    from .videos import parse_video  # noqa: PLC0415

    try:
        failure_videos = parse_video(args.video) if args.video else 0
        if args.suite:
            return _suite_main(args, failure_videos)
        config = BenchConfig(
            policies=args.policy, levels=args.level, terrains=args.terrain, objects=args.objects,
            episodes=EPISODES if args.episodes is None else args.episodes, seeds=args.seeds or SEEDS,
            max_steps=args.max_steps,
            checkpoints=parse_checkpoints(args.checkpoint, args.policy), videos=args.videos,
            episode_fn=args.episode_fn, motions=args.motion)
        outcome = run_bench(config, args.out, workers=args.workers, ray=args.ray, quiet=args.quiet,
                            failure_videos=failure_videos)
    except BenchError as exc:
        print(f"devigrasp bench: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # the runner has said how to resume
        return 130
    if not args.quiet:
        print((args.out / "table.md").read_text())
        errored = f", {outcome.errors} errored" if outcome.errors else ""
        print(f"{outcome.ran} episodes run{errored}, {outcome.skipped} already in {args.out} "
              f"({outcome.wall_time_s:.1f} s); summary, table and plots in {args.out}")
    return 0


def _suite_main(args: argparse.Namespace, failure_videos: int) -> int:
    from .suite import run_suite, suite_plan  # noqa: PLC0415

    given = [f"--{k}" for k, default in args.grid_defaults.items() if getattr(args, k) != default]
    if given:
        raise BenchConfigError(f"--suite {args.suite} sets the cells itself; drop {', '.join(given)} "
                               "(or drop --suite to run a grid of your own)")
    policies = list(dict.fromkeys(p for g in suite_plan(args.suite) for p in g.policies))
    outcomes = run_suite(args.suite, args.out, episodes=args.episodes, seeds=args.seeds,
                         checkpoints=parse_checkpoints(args.checkpoint, policies), max_steps=args.max_steps,
                         videos=args.videos, episode_fn=args.episode_fn, workers=args.workers, ray=args.ray,
                         quiet=args.quiet, failure_videos=failure_videos)
    if not args.quiet:
        print((args.out / "table.md").read_text())
        ran, skipped, errors = (sum(getattr(o, k) for o in outcomes) for k in ("ran", "skipped", "errors"))
        errored = f", {errors} errored" if errors else ""
        print(f"suite {args.suite}: {ran} episodes run{errored}, {skipped} already in {args.out} "
              f"({sum(o.wall_time_s for o in outcomes):.1f} s); summary, table.md, tables.tex and plots in {args.out}")
    return 0


bench = types.SimpleNamespace(add_arguments=_bench_add, main=_bench_main)


# --------------------------------------------------------------------------- devigrasp report


def _report_add(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dir", type=Path, metavar="DIR", help="a results folder written by `devigrasp bench`")
    parser.add_argument("--no-plots", action="store_true", help="write summary and table only")
    parser.add_argument("--paired", metavar="POLICY",
                        help="compare every other policy with POLICY on the episodes both ran: won, lost, "
                             "sign test, speed (a last section of table.md)")
    parser.add_argument("--latex", action="store_true",
                        help="also write DIR/tables.tex: the tables in the paper's layouts (booktabs, multirow)")
    parser.add_argument("--quiet", action="store_true", help="print nothing")


def _report_main(args: argparse.Namespace) -> int:
    from .report import write_report  # noqa: PLC0415

    write_report(args.dir, plots=not args.no_plots, quiet=args.quiet, paired=args.paired, latex=args.latex)
    return 0


report = types.SimpleNamespace(add_arguments=_report_add, main=_report_main)
