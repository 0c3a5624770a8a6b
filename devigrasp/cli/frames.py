"""``devigrasp frames``: record degraded camera frames with the true object pose.

Runs policy-driven episodes (the ``oracle`` classical policy by default, so the robot walks
up to the object, grasps and lifts it whatever the degradation) and keeps, every ``--every``
high-level steps, both views' degraded ``perception.CameraFrame`` with the truth
(``perception.frameset.FrameRecord``): the object's world pose, the table height, which
degradation operators fired. A view is kept when the target is at least partly in its mask,
or was in it before the degradation removed it (``DegradationInfo.removed_pixels > 0``: a
dropped or wholly occluded mask); a view with the target out of sight is not. The set, with
the objects' meshes and sizes, goes to one ``.npz`` (``perception.frameset.FrameSet.save``)
that the perception package reads without the simulator.

Episode seeds: each (object, episode index) gets the seed
``SeedSequence((--seed, crc32(object name), episode)).generate_state(1)[0]``, the same under
every level, so the levels show the same scenes (with the oracle policy, the same
trajectories) degraded differently, and adding an object leaves the others' seeds alone.

    devigrasp frames --out tests/data/frames.npz --objects mug_classic_090,ball_050
"""

from __future__ import annotations

import argparse
import sys
import zlib
from pathlib import Path

import numpy as np

DEFAULT_LEVELS = ("none", "difficult", "hard")


class FrameRecorder:
    """The ``recorder`` of ``run_task_episode``: collects one episode's kept frames.

    Call :meth:`start` before each episode; :meth:`add` (the episode loop calls it after the
    reset and after each step) keeps the views of every ``every``-th step; :meth:`close`
    ends the episode, keeping at most ``max_per_episode`` of its frames, evenly spread over
    it, in :attr:`records`.
    """

    def __init__(self, every: int = 4, max_per_episode: int | None = None):
        if every < 1:
            raise ValueError(f"every must be >= 1, got {every}")
        if max_per_episode is not None and max_per_episode < 1:
            raise ValueError(f"max_per_episode must be >= 1, got {max_per_episode}")
        self.every = every
        self.max_per_episode = max_per_episode
        self.records: list = []
        self.meshes: dict = {}
        self.sizes: dict = {}
        self._episode: list = []
        self._level = self._seed = None

    def start(self, level: str, seed: int) -> None:
        self._episode = []
        self._level, self._seed = level, int(seed)

    def add(self, task, obs, policy=None) -> None:
        from perception.frameset import FrameRecord

        if self._level is None:
            raise RuntimeError("FrameRecorder.start(level, seed) must be called before the episode")
        if obs.step % self.every:
            return
        name = obs.object_name
        if name not in self.sizes:
            from ..sim.objects import object_mesh

            mesh = object_mesh(task.object_spec)
            self.meshes[name] = (np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces))
            self.sizes[name] = np.asarray(task.object_spec.size, dtype=np.float64)
        for view, frame in obs.views.items():
            info = obs.degradation[view]
            if not frame.mask.any() and info.removed_pixels == 0:
                continue  # the target is out of this camera's sight
            # copies: the record must not share buffers the world may reuse next step
            frame = type(frame)(frame.mask.copy(), frame.depth.copy(), frame.K.copy(),
                                frame.T_world_camera.copy(), view=frame.view, time=frame.time)
            self._episode.append(FrameRecord(
                frame, obs.object_pose_world.copy(), name, obs.object_category, self._level, self._seed,
                obs.step, obs.table_height, info))

    def close(self) -> None:
        kept = self._episode
        m = self.max_per_episode
        if m is not None and len(kept) > m:
            idx = np.unique(np.round(np.linspace(0, len(kept) - 1, m)).astype(int))
            kept = [kept[i] for i in idx]
        self.records.extend(kept)
        self._episode = []
        self._level = self._seed = None


def episode_seed(seed: int, name: str, episode: int) -> int:
    """The seed of ``name``'s ``episode``-th episode (the same under every level)."""
    ss = np.random.SeedSequence((int(seed), zlib.crc32(name.encode("utf-8")), int(episode)))
    return int(ss.generate_state(1)[0])


def resolve_objects(objects: str, per_category: int | None) -> list[str]:
    """Object names from ``seen``/``unseen`` (the first ``per_category`` of each category, in
    library order) or a comma-separated list of names or object files."""
    from ..sim.objects import CATEGORIES, SPLITS, object_library, resolve_object

    if objects in SPLITS:
        n = 1 if per_category is None else per_category
        if n < 1:
            raise ValueError(f"--per-category must be >= 1, got {n}")
        lib = object_library(objects)
        names = []
        for cat in CATEGORIES:
            names += [s.name for s in lib if s.category == cat][:n]
        return names
    if per_category is not None:
        raise ValueError(f"--per-category applies to --objects {'|'.join(SPLITS)} only, not to a list of names")
    names = [t.strip() for t in objects.split(",") if t.strip()]
    if not names:
        raise ValueError(f"--objects is empty; give {'|'.join(SPLITS)} or NAME[,NAME...]")
    for n in names:
        resolve_object(n)  # raises ObjectError (a ValueError) listing the valid names
    if len(set(names)) != len(names):
        raise ValueError(f"--objects names an object twice: {objects}")
    return names


def parse_levels(text: str) -> list[str]:
    from perception import LEVELS

    levels = [t.strip() for t in text.split(",") if t.strip()]
    bad = [lv for lv in levels if lv not in LEVELS]
    if bad or not levels:
        raise ValueError(f"unknown level(s) {bad or [text]}; valid: {', '.join(LEVELS)}")
    if len(set(levels)) != len(levels):
        raise ValueError(f"--levels names a level twice: {text}")
    return levels


def add_arguments(parser: argparse.ArgumentParser) -> None:
    # nothing heavy imported here: every `devigrasp` command builds this parser
    parser.add_argument("--out", type=Path, required=True, help="the .npz file to write")
    parser.add_argument("--levels", default=",".join(DEFAULT_LEVELS),
                        help="comma-separated degradation levels: none, easy, medium, difficult, hard "
                             f"(default {','.join(DEFAULT_LEVELS)})")
    parser.add_argument("--objects", default="seen",
                        help="seen | unseen (--per-category objects of each category) | NAME[,NAME...] "
                             "(library names or .urdf/.obj/.stl files); default seen")
    parser.add_argument("--per-category", type=int, default=None,
                        help="objects per category for --objects seen|unseen (default 1)")
    parser.add_argument("--episodes", type=int, default=1, help="episodes per object and level (default 1)")
    parser.add_argument("--every", type=int, default=4, help="record every K-th high-level step (default 4)")
    parser.add_argument("--max-frames-per-episode", type=int, default=None,
                        help="keep at most M frames of an episode, evenly spread over it (default all)")
    parser.add_argument("--max-steps", type=int, default=150, help="episode step limit (default 150)")
    parser.add_argument("--seed", type=int, default=0, help="base seed of the episode seeds (default 0)")
    parser.add_argument("--terrain", default="flat", help="terrain (default flat)")
    parser.add_argument("--policy", default="oracle",
                        help="the classical policy driving the robot: oracle (the true pose; default) or an "
                             "estimator's (raw, ema, kalman, thm)")
    parser.add_argument("--depth-dtype", default="float16", choices=("float16", "float32"),
                        help="depth storage type (default float16: ~1 mm at 1-2 m)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar, no summary")


def _check(args: argparse.Namespace) -> tuple[list[str], list[str]]:
    from ..policies.classical import CLASSICAL_ESTIMATORS
    from ..sim.terrain import TERRAINS

    levels = parse_levels(args.levels)
    names = resolve_objects(args.objects, args.per_category)
    if args.policy not in CLASSICAL_ESTIMATORS:
        raise ValueError(f"unknown policy {args.policy!r}; valid: {', '.join(CLASSICAL_ESTIMATORS)}")
    if args.terrain not in TERRAINS:
        raise ValueError(f"unknown terrain {args.terrain!r}; valid: {', '.join(TERRAINS)}")
    for flag, value in (("--every", args.every), ("--episodes", args.episodes), ("--max-steps", args.max_steps)):
        if value < 1:
            raise ValueError(f"{flag} must be >= 1, got {value}")
    if args.max_frames_per_episode is not None and args.max_frames_per_episode < 1:
        raise ValueError(f"--max-frames-per-episode must be >= 1, got {args.max_frames_per_episode}")
    if args.seed < 0:
        raise ValueError(f"--seed must be >= 0, got {args.seed}")
    if args.out.is_dir():
        raise ValueError(f"--out {args.out} is a folder; give the .npz file to write")
    return levels, names


def record(args: argparse.Namespace):
    """Run the episodes ``args`` describe; the ``perception.frameset.FrameSet`` they gave."""
    from tqdm import tqdm

    from perception.frameset import FrameSet

    from ..bench.episode import get_task, make_policy, run_task_episode

    levels, names = _check(args)
    recorder = FrameRecorder(args.every, args.max_frames_per_episode)
    runs = [(name, level, e) for name in names for e in range(args.episodes) for level in levels]
    outcomes = []
    with tqdm(runs, desc="frames", unit="ep", disable=args.quiet, file=sys.stderr, dynamic_ncols=True) as bar:
        for name, level, e in bar:
            seed = episode_seed(args.seed, name, e)
            task = get_task(args.terrain, level, name, args.max_steps, render_views=True)
            policy = make_policy(args.policy)
            recorder.start(level, seed)
            try:
                out = run_task_episode(task, policy, seed, object_name=name, max_steps=args.max_steps,
                                       recorder=recorder)
            finally:
                recorder.close()
            outcomes.append(out.success)
            bar.set_postfix(object=name, level=level, frames=len(recorder.records))
    meta = {
        "command": "devigrasp frames",
        "levels": levels, "objects": names, "episodes": args.episodes, "every": args.every,
        "max_frames_per_episode": args.max_frames_per_episode, "max_steps": args.max_steps,
        "seed": args.seed, "terrain": args.terrain, "policy": args.policy,
        "episodes_succeeded": int(sum(outcomes)), "episodes_run": len(outcomes),
    }
    return FrameSet(recorder.records, recorder.meshes, recorder.sizes, meta)


def main(args: argparse.Namespace) -> int:
    frameset = record(args)
    if not len(frameset):
        raise ValueError("no frame showed the target; nothing written (try more steps or other objects)")
    path = frameset.save(args.out, depth_dtype=args.depth_dtype)
    if not args.quiet:
        size = path.stat().st_size
        print(f"wrote {path}: {len(frameset)} frames, {size / 1e6:.2f} MB "
              f"({frameset.meta['episodes_succeeded']}/{frameset.meta['episodes_run']} episodes succeeded)")
        for (level, category), n in frameset.counts("level", "category").items():
            print(f"  {level:<10} {category:<8} {n}")
    return 0
