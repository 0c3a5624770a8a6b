"""Run one benchmark episode: task + policy (+ video), the bench's episode function.

``run_episode(spec)`` is what ``devigrasp bench`` calls (by the import path
``devigrasp.bench.episode:run_episode``) in each worker. A worker keeps one ``GraspTask`` per terrain
and camera setting between episodes (building a world costs ~0.2 s; a reset ~2 ms), so the
same process serves a whole cell cheaply. Everything an episode draws comes from
``spec.episode_seed``: the same spec gives the same episode in any worker.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..task.grasp_task import GraspTask, StepObservation, TaskConfig

_TASKS: dict[tuple, GraspTask] = {}


def get_task(terrain: str, level: str, obj: str, max_steps: int = 150, render_views: bool = True,
             motion: str = "static", lean_contact: bool = False) -> GraspTask:
    """A cached task for this process (one world per terrain and table motion), reconfigured
    for the episode: every setting a caller may change is set on each call (a teacher's DAgger
    rollout turns the views off; a bench episode after it in the same process must see them
    again). ``lean_contact``: ``WorldConfig.lean_contact``, taken at the next reset."""
    key = (terrain, motion)
    task = _TASKS.get(key)
    if task is None:
        task = GraspTask(TaskConfig(terrain=terrain, level=level, object=obj, max_steps=max_steps,
                                    render_views=render_views, motion=motion))
        _TASKS[key] = task
    from dataclasses import replace

    task.config = replace(task.config, level=level, object=obj, max_steps=max_steps, render_views=render_views)
    task.world.config = replace(task.world.config, lean_contact=lean_contact)
    return task


def make_policy(name: str, checkpoint: str | None = None):
    from ..policies.classical import CLASSICAL_ESTIMATORS, ClassicalGraspPolicy

    if name in CLASSICAL_ESTIMATORS:
        if name == "tma" and checkpoint is not None:
            return ClassicalGraspPolicy(name, estimator_options={"model": checkpoint})
        return ClassicalGraspPolicy(name)
    if name == "teacher" or name.startswith("teacher-") or name.startswith("student"):
        try:
            import learning

            # the same episode on any CPU (learning.REPRODUCIBLE_KERNELS): before torch loads
            learning.pin_cpu_kernels()
            import learning.policies as lp  # noqa: F401  (the learning extra provides them)
        except ImportError as exc:
            raise RuntimeError(
                f"policy {name!r} needs the learning package (pip install -e '.[learn]') and a "
                f"checkpoint: {exc}") from exc
        if name.startswith("teacher-"):
            from ..policies.estimated import EstimatedPosePolicy

            return EstimatedPosePolicy(lp.load_policy("teacher", checkpoint), name.partition("-")[2])
        policy = lp.load_policy(name, checkpoint)
        if getattr(policy, "needs_estimate", None):
            # the pointer student points at candidates placed at an estimated object pose
            from ..policies.estimated import EstimatedPosePolicy

            return EstimatedPosePolicy(policy, policy.needs_estimate, hold="always", name=policy.name)
        return policy
    raise ValueError(f"unknown policy {name!r}; valid: {', '.join(CLASSICAL_ESTIMATORS)}, teacher, "
                     "teacher-<estimator>, student")


@dataclass
class EpisodeOutcome:
    success: bool
    steps: int
    failure_reason: str | None
    actions: np.ndarray
    timings: dict = field(default_factory=dict)
    log: list = field(default_factory=list)
    object: str = ""
    category: str = ""
    # pose error (``bench.pose.POSE_FIELDS``, ``PoseErrorTracker``): of the object pose the
    # policy committed to at its first final advance [mm, deg], its mean over the approach
    # [mm], the final advances started; ``None`` where the policy does not expose them
    pose_err_mm: float | None = None
    yaw_err_deg: float | None = None
    pose_err_approach_mm: float | None = None
    commits: int | None = None
    phase_steps: dict | None = None
    """steps the policy spent in each of its phases (a policy with a ``phase``), else None"""
    one_shot: bool | None = None
    """succeeded without backing off (``bench.pose.OneShotTracker``)"""
    table_overlap_m: float | None = None
    """[m] a moving table: the deepest it reached into the robot (``GraspTask.table_overlap_m``);
    None for a still one"""

    @property
    def pose(self) -> dict:
        """The ``bench.pose.POSE_FIELDS`` of the episode."""
        from .pose import POSE_FIELDS

        return {k: getattr(self, k) for k in POSE_FIELDS}


def run_task_episode(task: GraspTask, policy, seed: int, object_name: str | None = None,
                     max_steps: int | None = None, recorder=None) -> EpisodeOutcome:
    """Reset ``task`` to episode ``seed`` and let ``policy`` drive it to the end."""
    from .pose import OneShotTracker, PoseErrorTracker
    from ..grasps import grasps_for
    from ..sim.objects import object_com

    t_start = time.perf_counter()
    obs: StepObservation = task.reset(seed, object_name=object_name)
    grasps = grasps_for(task.object_spec)
    policy.reset(obs, grasps, task.object_spec.size, com=object_com(task.object_spec))
    limit = max_steps or task.config.max_steps
    actions = []
    policy_s = 0.0
    result = None
    pose = PoseErrorTracker()
    shot = OneShotTracker()
    phases: dict = {}
    if recorder is not None:
        recorder.add(task, obs, policy)
    for _ in range(limit):
        t0 = time.perf_counter()
        a = policy.act(obs)
        policy_s += time.perf_counter() - t0
        pose.observe(policy, obs.object_pose_world)  # the truth of the view the policy acted on
        phase = getattr(policy, "phase", None)
        if phase is not None:
            name = str(getattr(phase, "value", phase))
            phases[name] = phases.get(name, 0) + 1
        actions.append(a)
        result = task.step(a)
        obs = result.observation
        shot.observe((obs.arm_base_world @ obs.ee_pose_arm_base)[:3, 3], obs.object_pose_world[:3, 3])
        if recorder is not None:
            recorder.add(task, obs, policy)
        if result.terminated or result.truncated:
            break
    steps = task.step_index
    wall = time.perf_counter() - t_start
    success = bool(result is not None and result.success)
    reason = None if success else (result.failure_reason if result is not None and result.failure_reason else "timeout")
    timings = {
        "physics_s": task.timings["physics_ms"] / 1e3,
        "control_s": task.timings["control_ms"] / 1e3,
        "cameras_s": task.timings["cameras_ms"] / 1e3,
        "policy_s": policy_s,
        "total_s": wall,
        "step_ms": 1e3 * wall / max(1, steps),
    }
    return EpisodeOutcome(success, steps, reason, np.array(actions).reshape(-1, 9), timings,
                          list(getattr(policy, "log", [])), task.object_spec.name, task.object_spec.category,
                          **pose.result(), phase_steps=phases or None, one_shot=shot.one_shot(success),
                          table_overlap_m=None if task.world.table_path is None else round(task.table_overlap_m, 4))


class _Recorders:
    """Feeds the episode loop's recorder hook to several recorders."""

    def __init__(self, *recorders):
        self.recorders = [r for r in recorders if r is not None]

    def add(self, task, obs, policy=None) -> None:
        for r in self.recorders:
            r.add(task, obs, policy)


def play_spec(spec, lean_contact: bool = False, trace=None) -> EpisodeOutcome:
    """Run the episode an ``EpisodeSpec`` names, with its video when it asks for one; ``trace``:
    another recorder fed every step (``bench.replay``)."""
    task = get_task(spec.terrain, spec.level, spec.object, spec.max_steps,
                    motion=getattr(spec, "motion", "static"), lean_contact=lean_contact)
    policy = make_policy(spec.policy, spec.checkpoint)
    video = VideoRecorder(spec.video_path) if spec.video_path else None
    recorder = _Recorders(video, trace) if trace is not None else video
    try:
        return run_task_episode(task, policy, spec.episode_seed, object_name=spec.object,
                                max_steps=spec.max_steps, recorder=recorder)
    finally:
        if video is not None:
            video.close()


def run_episode(spec, lean_contact: bool = False):
    """The bench's episode function: ``EpisodeSpec`` → ``EpisodeResult``."""
    from .spec import EpisodeResult

    out = play_spec(spec, lean_contact)
    return EpisodeResult(
        success=out.success, steps=out.steps, failure_reason=out.failure_reason, actions=out.actions,
        object=out.object, category=out.category, wall_time_s=out.timings["total_s"], timings=out.timings,
        extra={"log": out.log[-20:], **({} if out.table_overlap_m is None else {"table_overlap_m": out.table_overlap_m})},
        **out.pose, phase_steps=out.phase_steps, one_shot=out.one_shot,
    )


def run_episode_lean_contact(spec):
    """``run_episode`` in a world with ``WorldConfig.lean_contact`` (``--episode-fn
    devigrasp.bench.episode:run_episode_lean_contact``), for a paired benchmark against it."""
    return run_episode(spec, lean_contact=True)


class VideoRecorder:
    """MP4 of an episode: the overview camera with the degraded forward and wrist views inset
    (mask·depth, as the policy sees them) and a caption (step, phase, estimator)."""

    def __init__(self, path: str | Path, fps: int = 6, size=(640, 360)):
        import imageio.v2 as imageio

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.size = size
        self.writer = imageio.get_writer(str(self.path), fps=fps, codec="libx264", quality=7,
                                         macro_block_size=8)
        self.frames = 0

    def add(self, task: GraspTask, obs: StepObservation, policy=None) -> None:
        import cv2

        from ..sim.imaging import masked_depth_to_bgr

        w, h = self.size
        img = task.world.render_overview(w, h)
        inset_w = w // 4
        y = 8
        for view in ("forward", "wrist"):
            fr = obs.views.get(view)
            if fr is None:
                continue
            bgr = masked_depth_to_bgr(fr.mask, fr.depth, scale=1)
            bgr = cv2.resize(bgr, (inset_w, int(inset_w * fr.mask.shape[0] / fr.mask.shape[1])),
                             interpolation=cv2.INTER_NEAREST)
            rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            hh = rgb.shape[0]
            img[y:y + hh, w - inset_w - 8:w - 8] = rgb
            cv2.rectangle(img, (w - inset_w - 9, y - 1), (w - 8, y + hh), (255, 255, 255), 1)
            cv2.putText(img, view, (w - inset_w - 4, y + 12), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1)
            y += hh + 8
        phase = getattr(getattr(policy, "phase", None), "value", "")
        text = f"step {obs.step:3d}  {phase}  {getattr(policy, 'estimator_name', '')}  level {task.config.level}"
        cv2.putText(img, text, (8, h - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(img, text, (8, h - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
        self.writer.append_data(img)
        self.frames += 1

    def close(self) -> None:
        self.writer.close()
