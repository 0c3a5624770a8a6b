"""Offline evaluation of the estimators under every degradation level (no simulator).

    python -m perception.evaluate [--json FILE] [--episodes N] [--steps N] [--seed S]
    python -m perception.evaluate --frames tests/data/frames.npz [--json FILE]

``--frames`` evaluates :func:`~perception.pose.estimate_pose` on a recorded frame set
(:class:`~perception.frameset.FrameSet`, ``devigrasp frames``) instead: per level, category
and view, the median and 90th percentile of the position error [mm] and of the yaw error
[deg] (modulo the model's symmetry) of single-view fits started 1 cm / 3° from the truth on the
table top the record names, the fraction of frames with a valid fit, and the median time of a
fit [ms]. Frames with the object lifted off the table or tilted more than 5° (knocked over:
not an upright pose), or with fewer than 4 target pixels, are left out.

Scenario (:class:`~perception.synthetic.BallScene`): a static ball (r = 4 cm) on a table,
seen at 96x54 by a forward camera approaching on a swaying trunk and a wrist camera closing
in from above, for ``steps`` high-level steps of 0.16 s. Per episode and level, each view is
degraded with a :class:`~perception.degrade.Degrader` seeded by the episode seed, described
once, and its back-projected point jittered; the same observations go to every estimator.

Jitter: DESIGN §5 puts it "on the estimated 3-D target position". Here that is each view's
estimated position -- its back-projected point, jittered with that view's stream -- before
the temporal estimators, which is where a real localiser's error enters and what the
estimators must be robust to (``--jitter-on measurement``, the default). Jitter added to the
*output* of the estimator (``--jitter-on estimate``) passes through every estimator
unchanged and only adds the same error floor to all of them.

Metrics per (estimator, level): ``rmse_m`` and ``p95_err_m`` of the distance between the
estimate and the true centre over the steps whose estimate is valid, and ``valid_frac``,
the fraction of all steps with a valid estimate.
"""

from __future__ import annotations

import argparse
import math
import json
import sys
import time as _time
from dataclasses import asdict, dataclass, field

import numpy as np

from .degrade import LEVELS, Degrader
from .descriptor import DescriptorConfig, describe_view
from .estimators import ESTIMATORS, make_estimator
from .errors import InvalidInputError
from .synthetic import BALL_SURFACE_OFFSET, BallScene

__all__ = ["EvalConfig", "evaluate", "evaluate_frames", "frames_table", "main", "markdown_table"]


@dataclass
class EvalConfig:
    """What :func:`evaluate` runs.

    Attributes:
        episodes: episodes per level (seeds ``seed .. seed + episodes - 1``).
        steps: high-level steps per episode.
        seed: first episode seed.
        levels: level names from :data:`~perception.degrade.LEVELS`.
        estimators: estimator names from :data:`~perception.estimators.ESTIMATORS`.
        jitter_on: ``"measurement"`` (each view's point) or ``"estimate"`` (the output).
        radius: ball radius [m].
    """

    episodes: int = 20
    steps: int = 100
    seed: int = 0
    levels: list[str] = field(default_factory=lambda: list(LEVELS))
    estimators: list[str] = field(default_factory=lambda: ["raw", "ema", "kalman", "thm"])
    jitter_on: str = "measurement"
    radius: float = 0.04
    frames: str | None = None
    """A recorded frame set (``.npz``) to evaluate ``estimate_pose`` on instead."""

    def __post_init__(self) -> None:
        bad = [lv for lv in self.levels if lv not in LEVELS]
        if bad:
            raise InvalidInputError(f"unknown levels {bad}; choose from {list(LEVELS)}")
        bad = [e for e in self.estimators if e not in ESTIMATORS]
        if bad:
            raise InvalidInputError(f"unknown estimators {bad}; choose from {list(ESTIMATORS)}")
        if self.jitter_on not in ("measurement", "estimate"):
            raise InvalidInputError(f"jitter_on must be 'measurement' or 'estimate', got {self.jitter_on!r}")
        if self.episodes < 1 or self.steps < 1:
            raise InvalidInputError("episodes and steps must be >= 1")


def evaluate(config: EvalConfig = EvalConfig()) -> dict:
    """Run the evaluation; returns ``{"config", "rows", "seconds"}`` (rows: one per pair)."""
    t0 = _time.perf_counter()
    desc = DescriptorConfig(surface_offset=BALL_SURFACE_OFFSET * config.radius)
    errs = {(e, lv): [] for e in config.estimators for lv in config.levels}
    valid = {(e, lv): 0 for e in config.estimators for lv in config.levels}
    total = 0
    for ep in range(config.episodes):
        scene = BallScene(seed=config.seed + ep, steps=config.steps, radius=config.radius)
        truth = scene.target
        clean = [scene.frames(k) for k in range(config.steps)]
        total += config.steps
        for lv in config.levels:
            deg = Degrader(lv, seed=config.seed + ep)
            ests = {e: make_estimator(e, descriptor=desc) for e in config.estimators}
            prev: dict = {}
            for k, frames in enumerate(clean):
                obs = []
                for fr in frames:
                    dfr, _ = deg.frame(fr, k)
                    o = describe_view(dfr, prev.get(fr.view), config=desc)
                    if o.valid:
                        prev[fr.view] = o
                        if config.jitter_on == "measurement":
                            o = o.with_point(deg.jitter(o.point, k, view=fr.view))
                    obs.append(o)
                t = k * scene.dt
                for e, est in ests.items():
                    r = est.update(obs, t)
                    if r.valid and r.position is not None:
                        p = r.position
                        if config.jitter_on == "estimate":
                            p = deg.jitter(p, k)
                        errs[(e, lv)].append(float(np.linalg.norm(p - truth)))
                        valid[(e, lv)] += 1
    rows = []
    for lv in config.levels:
        raw_rmse = None
        for e in config.estimators:
            a = np.asarray(errs[(e, lv)])
            rmse = float(np.sqrt(np.mean(a**2))) if a.size else float("nan")
            row = {
                "estimator": e,
                "level": lv,
                "rmse_m": rmse,
                "p95_err_m": float(np.percentile(a, 95)) if a.size else float("nan"),
                "valid_frac": valid[(e, lv)] / total,
                "steps": total,
            }
            if e == "raw":
                raw_rmse = rmse
            rows.append(row)
        for row in rows[-len(config.estimators) :]:
            row["rmse_vs_raw"] = (1.0 - row["rmse_m"] / raw_rmse) if raw_rmse else None
    return {"config": asdict(config), "rows": rows, "seconds": time_since(t0)}


def time_since(t0: float) -> float:
    return round(_time.perf_counter() - t0, 3)


def markdown_table(result: dict) -> str:
    """The rows as a Markdown table (errors in metres, reduction vs raw in percent)."""
    lines = [
        "| level | estimator | rmse_m | p95_err_m | valid_frac | RMSE cut vs raw |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for r in result["rows"]:
        cut = r.get("rmse_vs_raw")
        cut_s = "—" if cut is None or r["estimator"] == "raw" else f"{100 * cut:.0f} %"
        lines.append(
            f"| {r['level']} | {r['estimator']} | {r['rmse_m']:.4f} | {r['p95_err_m']:.4f} | "
            f"{r['valid_frac']:.3f} | {cut_s} |"
        )
    return "\n".join(lines)


def evaluate_frames(path, seed: int = 0) -> list[dict]:
    """Rows of :func:`~perception.pose.estimate_pose`'s errors on a recorded frame set (see
    the module docstring); the prior's offsets come from a generator seeded by ``seed``."""
    from .frameset import FrameSet
    from .pose import ObjectModel, estimate_pose, pose_error

    fs = FrameSet.load(path)
    models = {n: ObjectModel.from_mesh(V, F, name=n) for n, (V, F) in fs.meshes.items()}
    rng = np.random.default_rng(seed)
    cells: dict = {}
    for r in fs.records:
        f, T = r.frame, r.T_world_object
        if np.count_nonzero(f.mask) < 4 or T[2, 3] > r.table_height + 0.01 or T[2, 2] < math.cos(math.radians(5)):
            continue
        yaw = float(np.arctan2(T[1, 0], T[0, 0]))
        prior = (T[0, 3] + rng.normal(0, 0.01), T[1, 3] + rng.normal(0, 0.01), yaw + rng.normal(0, 0.05))
        t0 = _time.perf_counter()
        m = estimate_pose(f, models[r.object], r.table_height, prior)
        dt = _time.perf_counter() - t0
        cell = cells.setdefault((r.level, r.category, str(f.view)), {"err": [], "yaw": [], "t": [], "n": 0})
        cell["n"] += 1
        cell["t"].append(dt)
        if m.valid:
            e, y = pose_error(m.pose(), T, models[r.object].symmetry)
            cell["err"].append(e)
            cell["yaw"].append(y)
    rows = []
    for (level, category, view), c in sorted(cells.items()):
        err, yaw = np.array(c["err"]), np.array(c["yaw"])
        q = lambda a, p: round(float(np.percentile(a, p)), 1) if a.size else None  # noqa: E731
        rows.append({"level": level, "category": category, "view": view, "frames": c["n"],
                     "valid_frac": round(len(err) / c["n"], 3), "pos_mm_median": q(err, 50), "pos_mm_p90": q(err, 90),
                     "yaw_deg_median": q(yaw, 50), "yaw_deg_p90": q(yaw, 90),
                     "ms_median": round(1e3 * float(np.median(c["t"])), 2)})
    return rows


def frames_table(rows: list[dict]) -> str:
    """Markdown table of :func:`evaluate_frames` rows."""
    lines = ["| level | category | view | frames | valid | pos mm (median / p90) | yaw ° (median / p90) | ms |",
             "|---|---|---|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['level']} | {r['category']} | {r['view']} | {r['frames']} | {r['valid_frac']:.2f} | "
                     f"{r['pos_mm_median']} / {r['pos_mm_p90']} | {r['yaw_deg_median']} / {r['yaw_deg_p90']} | "
                     f"{r['ms_median']} |")
    return "\n".join(lines)


def _parse(argv: list[str] | None) -> tuple[EvalConfig, str | None]:
    p = argparse.ArgumentParser(prog="python -m perception.evaluate", description=__doc__.split("\n\n")[0])
    p.add_argument("--json", metavar="FILE", help="also write the result as JSON")
    p.add_argument("--episodes", type=int, default=EvalConfig.episodes)
    p.add_argument("--steps", type=int, default=EvalConfig.steps)
    p.add_argument("--seed", type=int, default=EvalConfig.seed)
    p.add_argument("--levels", default=",".join(LEVELS), help="comma-separated level names")
    p.add_argument("--estimators", default="raw,ema,kalman,thm", help="comma-separated estimator names")
    p.add_argument("--jitter-on", choices=("measurement", "estimate"), default="measurement")
    p.add_argument("--frames", metavar="FILE.npz", help="evaluate estimate_pose on a recorded frame set instead")
    a = p.parse_args(argv)
    cfg = EvalConfig(
        episodes=a.episodes, steps=a.steps, seed=a.seed,
        levels=[s for s in a.levels.split(",") if s], estimators=[s for s in a.estimators.split(",") if s],
        jitter_on=a.jitter_on,
    )  # fmt: skip
    cfg.frames = a.frames
    return cfg, a.json


def main(argv: list[str] | None = None) -> int:
    cfg, json_path = _parse(argv)
    if cfg.frames:
        try:
            rows = evaluate_frames(cfg.frames, seed=cfg.seed)
        except (OSError, InvalidInputError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        print(frames_table(rows))
        if json_path:
            with open(json_path, "w") as f:
                json.dump(rows, f, indent=2)
        return 0
    result = evaluate(cfg)
    print(markdown_table(result))
    print(f"\n{cfg.episodes} episodes x {cfg.steps} steps per level, jitter on {cfg.jitter_on}; {result['seconds']} s")
    if json_path:
        with open(json_path, "w") as f:
            json.dump(result, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
