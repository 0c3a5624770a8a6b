"""Micro-benchmarks of the perception hot paths, per view per step at 96x54.

    python -m perception.bench [--json FILE] [--repeats N]

:func:`run_benchmarks` returns medians in microseconds under names ``perception.*`` so that
``devigrasp perf`` can merge them:

- ``perception.degrade_us``: :meth:`Degrader.frame` at level ``difficult``, one view.
- ``perception.describe_us``: :func:`describe_view` of a degraded frame.
- ``perception.memory_us``: :meth:`TargetHoldMemory.update` with that observation.
- ``perception.view_pipeline_us``: the three above in one call sequence (target <= 50 µs).
- ``perception.backproject_us``: :func:`backproject` of a degraded frame.
- ``perception.recovery_step_us``: :meth:`TargetRecovery.update` for two views (one step).
- ``perception.pose_fit_us``: :func:`~perception.pose.estimate_pose` of one degraded view
  of the ball (a model free about the vertical: two parameters), started 1 cm off (budget
  ≤ 2 ms per view per step).
- ``perception.estimator.<name>_us``: ``update`` with the two views' pre-described
  observations, divided by the two views (per view per step; Kalman target <= 50 µs);
  ``perception.estimator.<name>_step_us`` is the whole two-view step; ``tma`` (with a model
  in ``assets/models/tma``) is fed the views' points as pose measurements and the forward
  camera's pose as its ego-motion, and its step includes its thm and kalman hypotheses
  (budget ≤ 1 ms).

Inputs are the analytic two-camera ball scene of :mod:`perception.synthetic` over a full
approach (the target's pixel count varies from tens to hundreds), degraded at ``difficult``,
so the medians include missing views, occlusions and gate decisions in realistic shares.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time

import numpy as np

from .degrade import Degrader
from .descriptor import describe_view
from .estimators import ESTIMATORS, make_estimator
from .frame import backproject
from .memory import TargetHoldMemory, TargetRecovery
from .pose import PoseMeasurement
from .synthetic import BallScene

__all__ = ["run_benchmarks", "main"]


def _median_us(samples: list[int]) -> float:
    return float(np.median(np.asarray(samples, dtype=np.float64))) / 1e3


def run_benchmarks(repeats: int = 2000, *, level: str = "difficult", seed: int = 0) -> dict[str, float]:
    """Median cost [µs] of each perception hot path; see the module docstring for names.

    Args:
        repeats: timed calls per entry (>= 10); each cycles through the scene's frames.
        level: degradation level of the inputs.
        seed: scene and degradation seed.
    """
    repeats = max(int(repeats), 10)
    pc = time.perf_counter_ns
    scene = BallScene(seed=seed, steps=100)
    clean = [scene.frames(k) for k in range(scene.steps)]
    deg = Degrader(level, seed=seed)
    views = [(k, fr) for k, frames in enumerate(clean) for fr in frames]
    n = len(views)

    # Warm up every path once (first-call costs are not what a camera loop pays).
    for k, fr in views[:8]:
        d, _ = deg.frame(fr, k)
        backproject(d)
        describe_view(d)

    res: dict[str, float] = {}

    t = []
    for i in range(repeats):
        k, fr = views[i % n]
        t0 = pc()
        deg.frame(fr, k)
        t.append(pc() - t0)
    res["perception.degrade_us"] = _median_us(t)

    degraded = [(k, deg.frame(fr, k)[0]) for k, fr in views]
    t = []
    prev = {}
    for i in range(repeats):
        k, d = degraded[i % n]
        p = prev.get(d.view)
        t0 = pc()
        o = describe_view(d, p)
        t.append(pc() - t0)
        if o.valid:
            prev[d.view] = o
    res["perception.describe_us"] = _median_us(t)

    obs = []
    prev = {}
    for k, d in degraded:
        o = describe_view(d, prev.get(d.view))
        if o.valid:
            prev[d.view] = o
        obs.append((k, o))
    mems = {"forward": TargetHoldMemory(), "wrist": TargetHoldMemory()}
    t = []
    for i in range(repeats):
        if i % n == 0:
            for m in mems.values():
                m.reset()
        k, o = obs[i % n]
        m = mems[o.view]
        t0 = pc()
        m.update(o, k)
        t.append(pc() - t0)
    res["perception.memory_us"] = _median_us(t)

    t = []
    prev = {}
    for i in range(repeats):
        if i % n == 0:
            for m in mems.values():
                m.reset()
            prev.clear()
        k, fr = views[i % n]
        m = mems[fr.view]
        p = prev.get(fr.view)
        t0 = pc()
        d, _ = deg.frame(fr, k)
        o = describe_view(d, p)
        m.update(o, k)
        t.append(pc() - t0)
        if o.valid:
            prev[fr.view] = o
    res["perception.view_pipeline_us"] = _median_us(t)

    t = []
    for i in range(repeats):
        k, d = degraded[i % n]
        t0 = pc()
        backproject(d)
        t.append(pc() - t0)
    res["perception.backproject_us"] = _median_us(t)

    steps = [[o for kk, o in obs[2 * k : 2 * k + 2]] for k in range(scene.steps)]
    rec = TargetRecovery(("forward", "wrist"))
    t = []
    for i in range(repeats):
        k = i % scene.steps
        if k == 0:
            rec.reset()
        t0 = pc()
        rec.update(steps[k], k)
        t.append(pc() - t0)
    res["perception.recovery_step_us"] = _median_us(t)

    from .pose import ObjectModel, estimate_pose

    g = np.random.default_rng(seed)
    sphere = g.normal(size=(400, 3))
    sphere = scene.radius * sphere / np.linalg.norm(sphere, axis=1, keepdims=True) + [0.0, 0.0, scene.radius]
    ball = ObjectModel.from_pieces([sphere], name="ball")
    base = scene.target - [0.0, 0.0, scene.radius]
    prior = (base[0] + 0.01, base[1] - 0.01, 0.0)
    fits = [d for k, d in degraded if np.count_nonzero(d.mask) >= 4]
    t = []
    for i in range(min(repeats, 10 * max(1, len(fits)))):
        if not fits:
            break
        d = fits[i % len(fits)]
        t0 = pc()
        estimate_pose(d, ball, float(base[2]), prior)
        t.append(pc() - t0)
    if t:
        res["perception.pose_fit_us"] = _median_us(t)

    # the learned fusion takes pose measurements and the arm base's pose: the views' points
    # as free-yaw measurements of a fit's usual spread, the forward camera's pose as the base
    pose_steps = [[None if o is None or not o.valid or o.point is None else PoseMeasurement(
        position=np.asarray(o.point, float), yaw=0.0, covariance=np.diag([1e-4, 1e-4, 1e-4, 1.0]), residual=0.002,
        coverage=0.8, valid=True, n_pixels=int(o.n_mask), view=o.view, time=o.time, symmetry="free") for o in step]
        for step in steps]
    for name in ESTIMATORS:
        if name == "tma":
            from .tma import DEFAULT_MODEL

            if not DEFAULT_MODEL.exists():
                continue  # timed once a model ships in assets/models/tma
        est = make_estimator(name)
        tma = name == "tma"
        t = []
        for i in range(repeats):
            k = i % scene.steps
            if k == 0:
                est.reset()
            step_obs = pose_steps[k] if tma else steps[k]
            t0 = pc()
            if tma:
                est.set_ego(scene.poses(k)["forward"])
            est.update(step_obs, k * scene.dt)
            t.append(pc() - t0)
        step_us = _median_us(t)
        res[f"perception.estimator.{name}_step_us"] = step_us
        res[f"perception.estimator.{name}_us"] = step_us / 2.0
    return res


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m perception.bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--json", metavar="FILE", help="write the medians (and the machine) as JSON")
    p.add_argument("--repeats", type=int, default=2000)
    a = p.parse_args(argv)
    res = run_benchmarks(a.repeats)
    width = max(len(k) for k in res)
    for k, v in res.items():
        print(f"{k:<{width}}  {v:8.2f} µs")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"machine": platform.processor() or platform.machine(), "python": platform.python_version(),
                       "repeats": a.repeats, "results": res}, f, indent=2)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
