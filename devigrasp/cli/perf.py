"""``devigrasp perf``: micro-benchmarks of the hot paths, reported as medians.

Each suite is a function returning ``{name: median}``; names carry their unit as a suffix
(``_ms``, ``_us``). Suites live next to the code they time and register here by import path,
so a missing optional part (say, a package not built yet) is reported rather than fatal.

- ``sim``: ``sim.physics_step_ms`` (one 10 ms control tick = 5 × 2 ms substeps, robot standing
  under zero torque on flat ground), ``sim.camera_frame_ms`` (one 96×54 forward or wrist
  frame with mask and depth), ``sim.world_reset_ms`` (``World.reset`` of a new seed),
  ``sim.world_reset_after_episode_ms`` (the same after the robot was simulated: it is reloaded),
  ``sim.world_build_ms`` (a new ``World``, robot loaded).
- ``task``: ``bench.high_level_step_ms``, one 0.16 s high-level step of the benchmark task
  (16 WBC ticks + physics, two degraded views, the ``thm`` classical policy), median over the
  first 40 steps of an episode on flat ground (walking, then reaching), and its split
  ``bench.step_physics_ms``, ``bench.step_control_ms``, ``bench.step_cameras_ms``,
  ``bench.step_policy_ms`` (perception + planning); ``bench.episode_reset_ms``.
- ``episodes``: six whole episodes (one per category, ``difficult``, ``thm``), every step
  timed: ``bench.episode_step_ms`` and per phase group (approach, grasp, lift and hold) the
  median step and its parts (``episode_benchmarks``). The walk of ``task`` is the cheap part
  of an episode: contact in the grasp and the lift costs more physics.
"""

from __future__ import annotations

import argparse
import importlib
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

from ..bench.perf import median_ms

SUITES = {
    "sim": "devigrasp.cli.perf:sim_benchmarks",
    "perception": "perception.bench:run_benchmarks",
    "controller": "devigrasp.cli.perf_controller:run_benchmarks",
    "bench": "devigrasp.bench.perf:run_benchmarks",
    "task": "devigrasp.cli.perf:task_benchmarks",
    "episodes": "devigrasp.cli.perf:episode_benchmarks",
}


def sim_benchmarks(repeats: int = 50) -> dict[str, float]:
    from ..sim import World, WorldConfig

    t0 = time.perf_counter()
    world = World(WorldConfig())
    build_ms = (time.perf_counter() - t0) * 1e3
    try:
        world.reset(0)
        seeds = iter(range(1, 10_000))
        out = {"sim.world_build_ms": build_ms}
        out["sim.world_reset_ms"] = median_ms(lambda: world.reset(next(seeds)), max(5, repeats // 5))

        def reset_after_episode():
            world.step()  # a simulated robot is reloaded on reset (contact cache: see World)
            world.reset(next(seeds))

        out["sim.world_reset_after_episode_ms"] = median_ms(reset_after_episode, max(5, repeats // 5))
        world.reset(0)
        out["sim.physics_step_ms"] = median_ms(world.step, repeats)
        world.reset(0)
        out["sim.camera_frame_ms"] = median_ms(lambda: world.render_view("forward"), repeats)
        out["sim.wrist_frame_ms"] = median_ms(lambda: world.render_view("wrist"), repeats)
        return out
    finally:
        world.close()


_PARTS = ("step", "physics", "control", "cameras", "policy")


def _timed_step(task, policy, obs) -> tuple:
    """One high-level step of ``policy`` on ``task``: its result, and its wall time and parts
    [ms] keyed by ``_PARTS``."""
    before = dict(task.timings)
    t0 = time.perf_counter()
    a = policy.act(obs)
    t1 = time.perf_counter()
    res = task.step(a)
    t2 = time.perf_counter()
    times = {"step": (t2 - t0) * 1e3, "policy": (t1 - t0) * 1e3}
    for k in ("physics", "control", "cameras"):
        times[k] = task.timings[f"{k}_ms"] - before[f"{k}_ms"]
    return res, times


def task_benchmarks(steps: int = 40) -> dict[str, float]:
    from ..grasps import grasps_for
    from ..policies import ClassicalGraspPolicy
    from ..task.grasp_task import GraspTask, TaskConfig
    from ..sim.objects import object_com

    with GraspTask(TaskConfig(level="difficult", object="mug_classic_090")) as task:
        t0 = time.perf_counter()
        obs = task.reset(0)
        reset_ms = (time.perf_counter() - t0) * 1e3
        policy = ClassicalGraspPolicy("thm")
        policy.reset(obs, grasps_for(task.object_spec), task.object_spec.size, com=object_com(task.object_spec))
        rows = {k: [] for k in _PARTS}
        for _ in range(steps):
            res, times = _timed_step(task, policy, obs)
            obs = res.observation
            for k, v in times.items():
                rows[k].append(v)
            if res.terminated or res.truncated:
                break
    out = {"bench.high_level_step_ms": float(np.median(rows["step"]))}
    for k in ("physics", "control", "cameras", "policy"):
        out[f"bench.step_{k}_ms"] = float(np.median(rows[k]))
    out["bench.episode_reset_ms"] = reset_ms
    return out


EPISODES = (("mug_classic_090", 1), ("box_block_060", 2), ("tool_hammer_220", 3), ("ball_050", 4),
            ("bowl_soup_140", 5), ("bottle_oval_250", 6))
"""(object, seed) of the episode suite: one per category, flat ground, ``difficult``, ``thm``."""

PHASE_GROUPS = {"approach": ("approach", "align", "wait"), "grasp": ("pregrasp", "grasp", "close", "retreat"),
                "lift": ("lift", "hold")}
"""The classical policy's phases, grouped as the episode suite reports them."""


def episode_benchmarks(episodes=EPISODES) -> dict[str, float]:
    """Whole benchmark episodes timed step by step: ``bench.episode_step_ms`` (median over
    every step of every episode), and per phase group (``PHASE_GROUPS``) the median step and
    its parts, ``bench.episode.<group>.{step,physics,control,cameras,policy}_ms``;
    ``bench.episode.successes`` of ``bench.episode.count``."""
    from ..bench.episode import get_task
    from ..grasps import grasps_for
    from ..policies import ClassicalGraspPolicy
    from ..sim.objects import object_com

    group_of = {p: g for g, ps in PHASE_GROUPS.items() for p in ps}
    rows: dict[str, dict[str, list]] = {g: {k: [] for k in _PARTS} for g in PHASE_GROUPS}
    every, wins = [], 0
    for obj, seed in episodes:
        task = get_task("flat", "difficult", obj)
        obs = task.reset(seed, object_name=obj)
        policy = ClassicalGraspPolicy("thm")
        policy.reset(obs, grasps_for(task.object_spec), task.object_spec.size, com=object_com(task.object_spec))
        for _ in range(task.config.max_steps):
            res, times = _timed_step(task, policy, obs)
            obs = res.observation
            g = rows[group_of.get(policy.phase.value, "grasp")]  # the phase the policy acted in
            for k, v in times.items():
                g[k].append(v)
            every.append(times["step"])
            if res.terminated or res.truncated:
                wins += bool(res.success)
                break
    out = {"bench.episode_step_ms": float(np.median(every)), "bench.episode.count": float(len(episodes)),
           "bench.episode.successes": float(wins)}
    for g, parts in rows.items():
        for k, v in parts.items():
            if v:
                out[f"bench.episode.{g}.{k}_ms"] = float(np.median(v))
    return out


def _load_suite(path: str):
    module, _, attr = path.partition(":")
    return getattr(importlib.import_module(module), attr)


def run_perf(only: list[str] | None = None, repeats: int = 50, quiet: bool = False) -> dict:
    """Run the selected suites; a suite whose module is missing is listed under ``skipped``."""
    names = only or list(SUITES)
    unknown = sorted(set(names) - set(SUITES))
    if unknown:
        raise ValueError(f"unknown perf suites {unknown}; valid: {', '.join(SUITES)}")
    results: dict[str, float] = {}
    skipped: dict[str, str] = {}
    for name in names:
        try:
            fn = _load_suite(SUITES[name])
        except (ImportError, AttributeError) as exc:
            skipped[name] = f"not available: {exc}"
            continue
        if not quiet:
            print(f"[perf] {name} …", file=sys.stderr, flush=True)
        results.update(fn(repeats=repeats) if "repeats" in fn.__code__.co_varnames else fn())
    return {
        "results": results,
        "skipped": skipped,
        "machine": {"python": platform.python_version(), "platform": platform.platform(),
                    "processor": platform.processor()},
        "statistic": "median",
    }


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", type=Path, help="write the figures to this JSON file")
    parser.add_argument("--only", type=lambda s: s.split(","), help=f"comma-separated suites ({', '.join(SUITES)})")
    parser.add_argument("--repeats", type=int, default=50, help="timed repetitions per entry (default 50)")


def main(args: argparse.Namespace) -> int:
    report = run_perf(args.only, repeats=args.repeats)
    width = max((len(k) for k in report["results"]), default=10)
    for key, value in report["results"].items():
        print(f"{key:<{width}}  {value:10.4f}")
    for key, why in report["skipped"].items():
        print(f"{key:<{width}}  skipped ({why})")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2))
        print(f"wrote {args.json}")
    return 0
