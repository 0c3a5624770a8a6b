"""Tiny episode functions for the benchmark runner's tests: fast, deterministic in the spec,
with hand-checkable outcomes. Named by import path (``bench_fakes:fake_episode``), as the
runner's workers import them; the tests directory is on ``sys.path`` under pytest.

- ``fake_episode``: success with probability ``SUCCESS[level] + BONUS[policy]``, drawn from
  the spec's seed; failures are ``timeout`` (max_steps steps) or ``fell``/``object_fallen``
  (fewer); actions are a seeded random walk, so AS-L1 is computed by ``metrics.as_l1``;
  the ``ESTIMATORS`` carry pose errors, the others none.
- ``failing_episode``: ``fake_episode``, but raises for every index ≡ 3 (mod 4).
- ``nan_episode``: returns a NaN AS-L1 (``EpisodeResult`` refuses it) for odd indices.
- ``slow_episode``: ``fake_episode`` after a fixed amount of single-threaded numpy work
  (``DEVIGRASP_FAKE_WORK`` iterations, default 2500 ≈ 0.3 s on the 2-core dev machine).
- ``crash_episode``: the process kills itself with SIGSEGV at index 2 (pool runs only!).
- ``pid_episode``: ``fake_episode`` with the worker's pid under ``extra``.
- ``filmed_episode``: ``fake_episode`` writing a stand-in file at ``video_path``;
  ``camera_shy_episode``: the same, succeeding whenever filmed.
"""

from __future__ import annotations

import os
import signal
import zlib

import numpy as np

from devigrasp.bench import EpisodeResult, EpisodeSpec
from devigrasp.bench.perf import busy_work

SUCCESS = {"none": 0.9, "easy": 0.7, "medium": 0.5, "difficult": 0.35, "hard": 0.2}
BONUS = {"oracle": 0.1, "thm": 0.05}
ESTIMATORS = ("raw", "ema", "kalman", "thm")
"""Policies whose fake episodes carry pose errors (``bench.pose.POSE_FIELDS``; 80 % commit)."""


def _rng(spec: EpisodeSpec) -> np.random.Generator:
    salt = [zlib.crc32(spec.policy.encode()), zlib.crc32(spec.level.encode())]
    return np.random.default_rng(np.random.SeedSequence([spec.episode_seed, *salt]))


def fake_episode(spec: EpisodeSpec) -> EpisodeResult:
    rng = _rng(spec)
    success = bool(rng.random() < SUCCESS[spec.level] + BONUS.get(spec.policy, 0.0))
    if success:
        steps, reason = int(rng.integers(30, 100)), None
    else:
        reason = str(rng.choice(["timeout", "timeout", "fell", "object_fallen"]))
        steps = spec.max_steps if reason == "timeout" else int(rng.integers(10, spec.max_steps))
    actions = np.clip(np.cumsum(rng.normal(0.0, 0.1, (steps, 9)), axis=0), -1, 1)
    pose = {}
    if spec.policy in ESTIMATORS:  # drawn last: the outcome above is what it was without them
        committed = rng.random() < 0.8
        pose = {"pose_err_approach_mm": float(rng.uniform(5, 60)), "commits": int(committed) + int(rng.random() < 0.2)}
        if committed:
            pose.update(pose_err_mm=float(rng.uniform(1, 40)), yaw_err_deg=float(rng.uniform(0, 20)))
    return EpisodeResult(success=success, steps=steps, failure_reason=reason, actions=actions,
                         timings={"fake": 0.0}, **pose)


def failing_episode(spec: EpisodeSpec) -> EpisodeResult:
    if spec.index % 4 == 3:
        raise RuntimeError(f"QP infeasible at step 7 (episode {spec.index})")
    return fake_episode(spec)


def nan_episode(spec: EpisodeSpec) -> EpisodeResult:
    if spec.index % 2:
        return EpisodeResult(success=False, steps=5, failure_reason="nan", as_l1=float("nan"))
    return fake_episode(spec)


def slow_episode(spec: EpisodeSpec) -> EpisodeResult:
    busy_work(int(os.environ.get("DEVIGRASP_FAKE_WORK", "2500")))
    return fake_episode(spec)


def crash_episode(spec: EpisodeSpec) -> EpisodeResult:
    if spec.index == 2:
        os.kill(os.getpid(), signal.SIGSEGV)
    return fake_episode(spec)


def pid_episode(spec: EpisodeSpec) -> EpisodeResult:
    res = fake_episode(spec)
    res.extra["pid"] = os.getpid()
    return res


def filmed_episode(spec: EpisodeSpec) -> EpisodeResult:
    """``fake_episode`` that writes a stand-in video file where ``spec.video_path`` is set."""
    if spec.video_path:
        with open(spec.video_path, "w") as f:
            f.write(f"video of {spec.key}\n")
    return fake_episode(spec)


def camera_shy_episode(spec: EpisodeSpec) -> EpisodeResult:
    """``filmed_episode``, but every filmed episode succeeds: a replay that does not reproduce."""
    res = filmed_episode(spec)
    if spec.video_path and not res.success:
        return EpisodeResult(success=True, steps=40, actions=res.actions[:40])
    return res
