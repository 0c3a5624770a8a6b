"""``devigrasp record-measurements``: per-step pose measurements with the truth, as one ``.npz``.

Runs the classical policy with its estimator (``thm`` by default) over objects × levels ×
motions × episodes and writes ``perception.sequences.MeasurementSequences`` (the schema is in
that module): what a learned fusion (``devigrasp train tma``) trains on.

    devigrasp record-measurements --out data/tma/train.npz --levels none,easy,medium,difficult,hard \\
        --motions static,dq1,dq2 --objects seen --episodes 1 --seed 1000 --workers 2
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    # nothing heavy imported here: every `devigrasp` command builds this parser
    parser.add_argument("--out", type=Path, required=True, help="the .npz file to write")
    parser.add_argument("--levels", default="easy,medium,difficult,hard",
                        help="comma-separated degradation levels (default easy,medium,difficult,hard)")
    parser.add_argument("--motions", default="static,dq1,dq2", help="comma-separated table motions (default all)")
    parser.add_argument("--objects", default="seen",
                        help="seen | unseen (--per-category objects of each category) | NAME[,NAME...]")
    parser.add_argument("--per-category", type=int, default=None,
                        help="objects per category for --objects seen|unseen (default 1)")
    parser.add_argument("--episodes", type=int, default=1, help="episodes per object, level and motion (default 1)")
    parser.add_argument("--max-steps", type=int, default=150, help="episode step limit (default 150)")
    parser.add_argument("--seed", type=int, default=1, help="base seed of the episode seeds (default 1)")
    parser.add_argument("--terrain", default="flat", help="terrain (default flat)")
    parser.add_argument("--estimator", default="thm", help="the classical policy's estimator (default thm)")
    parser.add_argument("--model", default=None,
                        help="the tma estimator's .onnx (with --estimator tma; default the shipped one)")
    parser.add_argument("--workers", type=int, default=1, help="processes (default 1; the file is the same)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")


def _split(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def main(args: argparse.Namespace) -> int:
    from ..sim.terrain import TERRAINS
    from ..training.measurements import MeasurementGrid, record_measurements
    from .frames import resolve_objects

    if args.terrain not in TERRAINS:
        raise ValueError(f"unknown terrain {args.terrain!r}; valid: {', '.join(TERRAINS)}")
    if args.out.is_dir():
        raise ValueError(f"--out {args.out} is a folder; give the .npz file to write")
    grid = MeasurementGrid(objects=resolve_objects(args.objects, args.per_category), levels=_split(args.levels),
                           motions=_split(args.motions), episodes=args.episodes, seed=args.seed,
                           max_steps=args.max_steps, terrain=args.terrain, estimator=args.estimator,
                           model=args.model)

    def progress(i, n, run, outcome):
        if not args.quiet:
            name, level, motion, e = run
            print(f"[{i + 1}/{n}] {name} {level} {motion} #{e}: {'success' if outcome.success else outcome.failure_reason}"
                  f" in {outcome.steps} steps", file=sys.stderr, flush=True)

    seqs = record_measurements(grid, args.out, progress, workers=args.workers)
    if not args.quiet:
        meta = seqs.meta
        print(f"wrote {args.out}: {len(seqs)} steps of {seqs.n_episodes} episodes "
              f"({meta['episodes_succeeded']} succeeded), views {', '.join(seqs.views)}")
    return 0
