"""Record measurement sequences (``perception.sequences``) from benchmark episodes.

The classical policy drives each episode with its estimator (``thm`` by default); a tap on
that estimator keeps, every step, the per-view pose measurements it was fed and what it
answered, and the episode's observation gives the rest: what the degradation did to each
view, the arm-base pose and the true object pose. What a learned fusion trains on, with the
recording estimator's answers beside the truth for comparison.

Episode seeds: ``SeedSequence((seed, crc32(object), episode)).generate_state(1)[0]`` (the
rule of ``devigrasp frames``), the same under every level and motion, so a grid shows the same
scenes degraded and moved differently.
"""

from __future__ import annotations

import json
import math
import zlib
from dataclasses import dataclass, field

import numpy as np

from perception.pose import PoseMeasurement
from perception.sequences import SCHEMA_VERSION, MeasurementSequences

__all__ = ["MeasurementGrid", "MeasurementRecorder", "record_measurements", "episode_seed"]

MOTIONS = ("static", "dq1", "dq2")


def episode_seed(seed: int, name: str, episode: int) -> int:
    """The seed of ``name``'s ``episode``-th episode (the same under every level and motion)."""
    ss = np.random.SeedSequence((int(seed), zlib.crc32(name.encode("utf-8")), int(episode)))
    return int(ss.generate_state(1)[0])


class _EstimatorTap:
    """Stands in for the policy's estimator: forwards everything, keeps each ``update``'s
    inputs and answer."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.calls: list = []

    def update(self, observations, time):
        est = self.inner.update(observations, time)
        self.calls.append((list(observations), est, bool(self.inner.moving)))
        return est

    def __getattr__(self, name):
        return getattr(self.inner, name)


class MeasurementRecorder:
    """The ``recorder`` of ``bench.episode.run_task_episode``: one row per step the policy
    updated its estimator on, paired with the observation it acted on.

    Call :meth:`start` with the policy before each episode (it taps the estimator) and
    :meth:`close` after it; :meth:`sequences` gives everything recorded so far.
    """

    def __init__(self) -> None:
        self.rows: list[dict] = []
        self.episodes: list[dict] = []
        self.views: tuple | None = None
        self._tap = None
        self._obs = None
        self._episode: dict | None = None

    def start(self, policy, *, seed: int, level: str, motion: str, object_name: str) -> None:
        if getattr(policy, "estimator", None) is None:
            raise ValueError("the policy has no estimator to record (the oracle sees the true pose)")
        inner = policy.estimator.inner if isinstance(policy.estimator, _EstimatorTap) else policy.estimator
        self._tap = _EstimatorTap(inner)
        policy.estimator = self._tap
        policy.target.estimator = self._tap
        self._obs = None
        self._episode = {"seed": int(seed), "level": level, "motion": motion, "object": object_name,
                         "start": len(self.rows)}

    def add(self, task, obs, policy=None) -> None:
        if self._episode is None:
            raise RuntimeError("MeasurementRecorder.start(policy, ...) must be called before the episode")
        if self._obs is not None and self._tap.calls:
            self._row(self._obs, *self._tap.calls[-1])
        self._tap.calls.clear()
        self._obs = obs

    def close(self, policy, success: bool) -> None:
        ep = self._episode
        ep.update(end=len(self.rows), success=bool(success), symmetry=str(policy.symmetry),
                  category=str(getattr(self._obs, "object_category", "")))
        self.episodes.append(ep)
        self._episode = self._obs = None

    def _row(self, obs, measurements, est, moving) -> None:
        views = tuple(obs.views)
        if self.views is None:
            self.views = views
        elif views != self.views:
            raise ValueError(f"views changed from {self.views} to {views}")
        V = len(views)
        r = {"meas_valid": np.zeros(V, bool), "meas_position": np.full((V, 3), np.nan),
             "meas_yaw": np.full(V, np.nan), "meas_cov": np.full((V, 4, 4), np.nan),
             "meas_residual": np.full(V, np.inf), "meas_coverage": np.zeros(V), "meas_pixels": np.zeros(V, int)}
        for v, m in enumerate(measurements[:V]):
            if not isinstance(m, PoseMeasurement):
                continue
            r["meas_pixels"][v] = m.n_pixels
            if m.valid and m.position is not None:
                r["meas_valid"][v] = True
                r["meas_position"][v] = m.position
                r["meas_yaw"][v] = m.yaw
                if m.covariance is not None:
                    r["meas_cov"][v] = m.covariance
                r["meas_residual"][v] = m.residual
                r["meas_coverage"][v] = m.coverage
        deg = [obs.degradation.get(v) for v in views]
        r["deg_dropout"] = np.array([bool(d and d.dropout) for d in deg])
        r["deg_occlusion"] = np.array([bool(d and d.occlusion) for d in deg])
        r["deg_removed"] = np.array([int(d.removed_pixels) if d else 0 for d in deg])
        r["deg_noisy"] = np.array([int(d.noisy_pixels) if d else 0 for d in deg])
        T = np.asarray(obs.object_pose_world, float)
        r.update(step=int(obs.step), time=float(obs.time), arm_base_world=np.asarray(obs.arm_base_world, float),
                 base_velocity=np.asarray(obs.base_velocity, float), moving=moving,
                 object_position=T[:3, 3].copy(), object_yaw=math.atan2(T[1, 0], T[0, 0]),
                 est_valid=bool(est.valid and est.position is not None),
                 est_position=np.full(3, np.nan) if est.position is None else np.asarray(est.position, float),
                 est_yaw=np.nan if est.yaw is None else float(est.yaw))
        self.rows.append(r)

    def sequences(self, meta: dict | None = None) -> MeasurementSequences:
        """Everything recorded, as :class:`~perception.sequences.MeasurementSequences`."""
        if not self.rows:
            raise ValueError("no step was recorded (no episode reached a policy step)")
        dtypes = {"meas_position": np.float32, "meas_yaw": np.float32, "meas_cov": np.float32,
                  "meas_residual": np.float32, "meas_coverage": np.float32, "meas_pixels": np.int32,
                  "deg_removed": np.int32, "deg_noisy": np.int32, "step": np.int32, "time": np.float64,
                  "arm_base_world": np.float64, "base_velocity": np.float32, "object_position": np.float64,
                  "object_yaw": np.float64, "est_position": np.float32, "est_yaw": np.float32}
        a = {k: np.asarray([r[k] for r in self.rows], dtype=dtypes.get(k)) for k in self.rows[0]}
        eps = self.episodes
        a["episode"] = np.concatenate([np.full(e["end"] - e["start"], i, np.int32) for i, e in enumerate(eps)])
        a["ep_offset"] = np.array([0] + [e["end"] for e in eps], np.int64)
        a["views"] = np.array(self.views)
        for key in ("seed", "success"):
            a[f"ep_{key}"] = np.array([e[key] for e in eps], np.int64 if key == "seed" else bool)
        for key in ("level", "motion", "object", "category", "symmetry"):
            a[f"ep_{key}"] = np.array([str(e[key]) for e in eps])
        a["meta"] = np.array(json.dumps({"schema_version": SCHEMA_VERSION, **(meta or {})}))
        return MeasurementSequences(a)


@dataclass
class MeasurementGrid:
    """Which episodes to record: every object × level × motion × episode index."""

    objects: list
    levels: list = field(default_factory=lambda: ["easy", "medium", "difficult", "hard"])
    motions: list = field(default_factory=lambda: list(MOTIONS))
    episodes: int = 1
    seed: int = 1
    max_steps: int = 150
    terrain: str = "flat"
    estimator: str = "thm"
    model: str | None = None
    """The ``tma`` estimator's ``.onnx`` (None: the shipped one); for ``estimator="tma"`` only."""

    def __post_init__(self) -> None:
        from perception import LEVELS

        from ..policies.classical import CLASSICAL_ESTIMATORS

        bad = [lv for lv in self.levels if lv not in LEVELS]
        if bad or not self.levels:
            raise ValueError(f"unknown level(s) {bad or self.levels}; valid: {', '.join(LEVELS)}")
        bad = [m for m in self.motions if m not in MOTIONS]
        if bad or not self.motions:
            raise ValueError(f"unknown motion(s) {bad or self.motions}; valid: {', '.join(MOTIONS)}")
        if self.estimator not in CLASSICAL_ESTIMATORS or self.estimator == "oracle":
            valid = [e for e in CLASSICAL_ESTIMATORS if e != "oracle"]
            raise ValueError(f"unknown recording estimator {self.estimator!r}; valid: {', '.join(valid)}")
        if self.model is not None and self.estimator != "tma":
            raise ValueError(f"a model is for the tma estimator, not {self.estimator!r}")
        if self.episodes < 1 or self.max_steps < 1 or self.seed < 0 or not self.objects:
            raise ValueError("need objects, episodes >= 1, max_steps >= 1 and seed >= 0")

    def runs(self) -> list[tuple]:
        return [(o, lv, m, e) for o in self.objects for e in range(self.episodes) for lv in self.levels
                for m in self.motions]


def _record_run(grid: MeasurementGrid, index: int):
    """Record run ``index`` of ``grid``: ``(index, rows, episode dict, views, outcome)``."""
    from ..bench.episode import get_task, make_policy, run_task_episode

    name, level, motion, e = grid.runs()[index]
    seed = episode_seed(grid.seed, name, e)
    task = get_task(grid.terrain, level, name, grid.max_steps, render_views=True, motion=motion)
    policy = make_policy(grid.estimator, grid.model)
    rec = MeasurementRecorder()
    rec.start(policy, seed=seed, level=level, motion=motion, object_name=name)
    outcome = run_task_episode(task, policy, seed, object_name=name, max_steps=grid.max_steps, recorder=rec)
    rec.close(policy, outcome.success)
    ep = {k: v for k, v in rec.episodes[0].items() if k not in ("start", "end")}
    return index, rec.rows, ep, rec.views, outcome


def record_measurements(grid: MeasurementGrid, out=None, progress=None, workers: int = 1) -> MeasurementSequences:
    """Run ``grid``'s episodes with the classical policy and its estimator; the sequences
    (written to ``out`` as ``.npz`` when given). ``progress(i, n, run, outcome)`` after each.
    workers: processes (the file is the same whatever their number: episodes keep the grid's
    order)."""
    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    runs = grid.runs()
    done: dict = {}

    def finished(result, k):
        done[result[0]] = result
        if progress is not None:
            progress(k, len(runs), runs[result[0]], result[4])

    if workers == 1:
        for i in range(len(runs)):
            finished(_record_run(grid, i), i)
    else:
        from concurrent.futures import ProcessPoolExecutor, as_completed

        from ..bench.runner import _mp_context

        with ProcessPoolExecutor(max_workers=workers, mp_context=_mp_context()) as pool:
            futures = [pool.submit(_record_run, grid, i) for i in range(len(runs))]
            for k, fut in enumerate(as_completed(futures)):
                finished(fut.result(), k)
    rec = MeasurementRecorder()
    for i in range(len(runs)):
        _, rows, ep, views, _ = done[i]
        if not rows:
            continue
        if rec.views is not None and views != rec.views:
            raise ValueError(f"views changed from {rec.views} to {views}")
        rec.views = views
        rec.episodes.append({**ep, "start": len(rec.rows), "end": len(rec.rows) + len(rows)})
        rec.rows.extend(rows)
    succeeded = sum(bool(done[i][4].success) for i in done)
    meta = {"command": "devigrasp record-measurements", "estimator": grid.estimator, "terrain": grid.terrain,
            "levels": grid.levels, "motions": grid.motions, "objects": grid.objects, "episodes": grid.episodes,
            "seed": grid.seed, "max_steps": grid.max_steps, "episodes_run": len(runs),
            "episodes_succeeded": int(succeeded)}
    seqs = rec.sequences(meta)
    if out is not None:
        seqs.save(out)
    return seqs
