"""``devigrasp train teacher|student --config FILE --out DIR``: train the learned policies.

The simulator side of ``learning`` (DESIGN §1: ``learning`` never imports PyBullet): rollout
workers that own a ``GraspTask`` / the Gymnasium env, the classical ``oracle`` as the expert that
labels any visited state, and the training loops over ``learning``'s networks and losses.

Teacher (``kind: teacher``)
    1. ``bc``: DAgger with the ``oracle`` as the expert, on privileged features only (no camera
       rendering). Iteration 0 (β = 1) is plain behaviour cloning on oracle episodes; later
       iterations execute the teacher with probability 1 − β and label its states with the
       oracle run alongside. ``bc.iterations: 1`` is pure BC.
    2. ``ppo``: PPO fine-tuning in ``devigrasp/DeViGrasp-v0`` with the env's documented reward
       (approach −0.5·d, lift increments, +1 per held step, +10 success, −0.02·‖Δa‖₁ action
       rate, −5 failure), a critic warm-up and a decaying BC term toward the oracle's labels on
       the rollout states (``learning.ppo``). A pointer-head teacher's command is not a
       Gaussian's mean: PPO then fine-tunes its two decisions, the gate and the candidate it
       opens on, drawn by ``TeacherPolicy.explore``, with the rest of its outputs anchored to
       the network PPO started from (``learning.ppo.DecisionPPO``; in ``log.csv`` ``loss`` is
       then that anchor loss and ``std`` the decisions' entropy). ``init_checkpoint`` starts
       from a trained checkpoint, e.g. the shipped teacher with ``dagger.iterations: 0``.
Student (``kind: student``)
    ``dagger``: rollouts under the configured degradation (``difficult``), labelled by the
    teacher checkpoint (``labeler: teacher``) or the ``oracle`` (``labeler: oracle``), MSE on
    whole episodes (the GRU runs from a zero state per episode), aggregated, retrained.

``DIR`` gets ``config.json`` (the resolved config), ``log.csv`` (one row per iteration),
``curves.png``, ``<kind>.pt`` + ``<kind>.json`` (the checkpoint, its JSON saying how it was
made), ``state.pt`` / ``state.json`` (to ``--resume``) and ``data/`` (the aggregated episodes,
compressed, so a resumed DAgger keeps its data).

Workers: ``--workers N`` processes (spawned; each owns one world and uses one torch thread);
``--workers 1`` runs everything in this process.
"""

from __future__ import annotations

import csv
import io
import json
import math
import multiprocessing as mp
import os
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from multiprocessing.connection import wait
from pathlib import Path

import numpy as np

from learning.ppo_config import PPOConfig

from ..bench.spec import ESTIMATED_TEACHER_ESTIMATORS

KINDS = ("teacher", "student")
ESTIMATOR_LABELERS = ESTIMATED_TEACHER_ESTIMATORS
LABELERS = ("oracle", "teacher") + ESTIMATOR_LABELERS
"""Who labels a DAgger rollout's states: the classical ``oracle`` (true object pose), a trained
teacher (``teacher_checkpoint``), or a classical estimator's policy (``ESTIMATOR_LABELERS``,
pointer students only, whose ``model.estimator`` it must be: it is filled in when absent). The
last reads the same degraded views as the student, so its plan is made on the very estimate the
student's candidates sit at, and its grasp, jaw opening and retries are ones the student can
see the reason for."""


# ------------------------------------------------------------------------------------ config

@dataclass(frozen=True)
class DaggerSection:
    iterations: int = 4
    episodes: int = 40
    """Episodes collected per iteration."""
    beta0: float = 1.0
    decay: float = 0.5
    epochs: int = 4
    """Passes over the aggregate after each iteration."""
    batch: int = 256
    """Steps (teacher) or whole episodes (student) per gradient step."""
    learning_rate: float = 1e-3
    max_dataset_steps: int | None = None
    """Cap on the aggregate (oldest episodes dropped); None keeps everything."""
    lift_lookahead: int = 0
    """The expert's lift labels name the waypoint this many past the one it moves toward
    (``ClassicalConfig.lift_label_lookahead``)."""


@dataclass(frozen=True)
class PPOSection(PPOConfig):
    """The ``ppo`` section of a config: ``learning.ppo_config.PPOConfig``'s hyper-parameters
    plus how long to fine-tune and the actor's initial log-std."""

    iterations: int = 0
    steps_per_worker: int = 128
    init_log_std: float = -1.6


@dataclass(frozen=True)
class TrainConfig:
    kind: str = "teacher"
    seed: int = 0
    terrain: str = "flat"
    objects: str = "seen"
    level: str = "none"
    """Degradation level of the rollouts (the teacher ignores the views: ``none``)."""
    max_steps: int = 150
    model: dict = field(default_factory=dict)
    """``learning.teacher.TeacherConfig`` or ``learning.student.StudentConfig`` fields."""
    dagger: DaggerSection = DaggerSection()
    ppo: PPOSection = PPOSection()
    labeler: str = "oracle"
    """``LABELERS``: ``oracle``, ``teacher`` (then ``teacher_checkpoint``) or, for a pointer
    student, its estimator's classical policy (``thm``, ``raw``, ...)."""
    teacher_checkpoint: str | None = None
    init_checkpoint: str | None = None
    """Start from this checkpoint's weights and model config (``model`` must then be empty),
    e.g. a shipped teacher to fine-tune with PPO alone (``dagger.iterations: 0``); a relative
    path is taken from the working directory, else from the repository's root."""
    pointer_init: str | None = None
    """Student: a pointer teacher checkpoint the pointer student's pointer part starts from
    (``learning.student.init_pointer_from_teacher``); ``model.pointer`` may then be ``{}`` (it
    becomes the teacher's config) or must match it. Resolved as ``init_checkpoint``."""
    seed_offset: int = 10_000_000
    """Training episode seeds start here (the bench draws its own)."""

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"unknown kind {self.kind!r}; valid: {', '.join(KINDS)}")
        if self.labeler not in LABELERS:
            raise ValueError(f"unknown labeler {self.labeler!r}; valid: {', '.join(LABELERS)}")
        if self.labeler == "teacher" and not self.teacher_checkpoint:
            raise ValueError("labeler 'teacher' needs teacher_checkpoint")
        if self.kind == "teacher" and self.labeler != "oracle":
            raise ValueError("the teacher is labelled by the oracle")
        if self.labeler in ESTIMATOR_LABELERS:
            if self.kind != "student" or not (self.model.get("pointer") is not None or self.pointer_init):
                raise ValueError(f"labeler {self.labeler!r} labels a pointer student (model.pointer) only")
            estimator = self.model.setdefault("estimator", self.labeler)
            if estimator != self.labeler:
                raise ValueError(f"labeler {self.labeler!r} labels on its own estimate, but model.estimator is "
                                 f"{estimator!r}: make them the same")
        if self.dagger.iterations < 0 or self.dagger.episodes < 1 or self.ppo.iterations < 0:
            raise ValueError("iterations must be >= 0 and episodes >= 1")
        if self.init_checkpoint and self.model:
            raise ValueError("give the model either as 'model' or as 'init_checkpoint' (whose config it "
                             "then is), not both")
        if self.pointer_init and (self.kind != "student" or self.init_checkpoint):
            raise ValueError("pointer_init starts a new student's pointer part: it needs kind 'student' "
                             "and no init_checkpoint")
        if self.pointer_init and self.model.get("pointer") is None:
            raise ValueError("pointer_init needs model.pointer ({} takes the teacher's config)")
        if self.ppo.gate_temperature <= 0 or self.ppo.pointer_temperature <= 0:
            raise ValueError("ppo.gate_temperature and ppo.pointer_temperature must be > 0")

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        d = dict(d)
        known = {f for f in cls.__dataclass_fields__}
        unknown = sorted(set(d) - known - {"comment"})
        if unknown:
            raise ValueError(f"unknown config keys {unknown}; valid: {', '.join(sorted(known))}")
        d.pop("comment", None)
        if "dagger" in d:
            d["dagger"] = DaggerSection(**d["dagger"])
        if "ppo" in d:
            d["ppo"] = PPOSection(**d["ppo"])
        return cls(**d)

    def to_dict(self) -> dict:
        return asdict(self)


def resolve_checkpoint(path) -> Path:
    """A config's checkpoint path: as given if it exists (relative to the working directory),
    else relative to the repository's root (``assets/models/...`` from anywhere)."""
    from ..sim.paths import REPO_DIR

    p = Path(path).expanduser()
    if not p.exists() and not p.is_absolute() and (REPO_DIR / p).exists():
        p = REPO_DIR / p
    if not p.exists():
        raise ValueError(f"checkpoint {path} does not exist (nor under {REPO_DIR})")
    return p


def load_config(path, kind: str) -> TrainConfig:
    doc = json.loads(Path(path).read_text())
    doc.setdefault("kind", kind)
    cfg = TrainConfig.from_dict(doc)
    if cfg.kind != kind:
        raise ValueError(f"{path} configures a {cfg.kind!r}, not a {kind!r}")
    return cfg


# ----------------------------------------------------------------------------------- workers

def graspable_objects(objects: str) -> list[str]:
    """The split's objects that have offline grasp candidates (an object whose cached set is
    empty cannot be grasped by the expert either; it is left out of training, with a note)."""
    from ..grasps import NoGraspFound, grasps_for
    from ..sim.objects import object_library, resolve_object

    specs = object_library(objects) if objects in ("seen", "unseen") else [resolve_object(objects)]
    names, skipped = [], []
    for spec in specs:
        try:
            grasps_for(spec)
            names.append(spec.name)
        except NoGraspFound:
            skipped.append(spec.name)
    if skipped:
        print(f"training leaves out {len(skipped)} object(s) without grasp candidates: {', '.join(skipped)}",
              file=sys.stderr)
    if not names:
        raise ValueError(f"no object of {objects!r} has grasp candidates")
    return names


def _state_bytes(net) -> bytes:
    import torch

    buf = io.BytesIO()
    torch.save({k: v.detach().cpu() for k, v in net.state_dict().items()}, buf)
    return buf.getvalue()


def _load_bytes(net, data: bytes) -> None:
    import torch

    net.load_state_dict(torch.load(io.BytesIO(data), map_location="cpu", weights_only=True))


class Worker:
    """One process's simulator: a ``GraspTask`` for labelled episodes, an env for PPO."""

    def __init__(self, cfg: TrainConfig, worker_id: int = 0):
        import torch

        torch.set_num_threads(1)
        self.cfg, self.id = cfg, worker_id
        self._nets: dict = {}
        self._teacher = None
        self._env = None

    # -- networks ---------------------------------------------------------------------------
    def _net(self, kind: str, model_cfg: dict, state: bytes | None):
        from learning import checkpoint as ckpt

        key = (kind, json.dumps(model_cfg, sort_keys=True))
        if key not in self._nets:
            self._nets[key] = ckpt.build(kind, model_cfg).eval()
        net = self._nets[key]
        if state is not None:
            _load_bytes(net, state)
        return net

    def _expert(self):
        if self.cfg.labeler == "teacher":
            if self._teacher is None:
                from learning.policies import load_network

                self._teacher = load_network(self.cfg.teacher_checkpoint, "teacher")[0]
            from learning.policies import TeacherPolicy

            return TeacherPolicy(self._teacher)
        from ..policies.classical import ClassicalGraspPolicy

        # the expert's lift follows the learner's goal (ClassicalConfig.follow_goal)
        return ClassicalGraspPolicy(self.cfg.labeler, self._expert_config())

    def _expert_config(self):
        from ..policies.classical import ClassicalConfig

        return ClassicalConfig(follow_goal=True, lift_label_lookahead=self.cfg.dagger.lift_lookahead)

    # -- labelled episodes (BC / DAgger) ----------------------------------------------------
    def episode(self, seed: int, obj: str, beta: float, learner: bytes | None, model_cfg: dict) -> dict:
        """One episode executing the expert w.p. ``beta`` per step (else the learner),
        recording the learner kind's features and the expert's label at every step."""
        import torch

        from learning.features import StudentFeaturizer, TeacherFeaturizer
        from learning.policies import StudentPolicy, TeacherPolicy

        from ..bench.episode import get_task
        from ..grasps import grasps_for
        from ..sim.objects import object_com

        cfg = self.cfg
        if cfg.kind == "student" and model_cfg.get("pointer"):
            return self._pointer_student_episode(seed, obj, beta, learner, model_cfg)
        t0 = time.perf_counter()
        task = get_task(cfg.terrain, cfg.level, obj, cfg.max_steps, render_views=cfg.kind == "student")
        obs = task.reset(seed, object_name=obj)
        grasps = grasps_for(task.object_spec)
        size = task.object_spec.size
        expert = self._expert()
        expert.reset(obs, grasps, size, com=object_com(task.object_spec))
        policy = None
        if learner is not None and beta < 1.0:
            net = self._net(cfg.kind, model_cfg, learner)
            policy = TeacherPolicy(net) if cfg.kind == "teacher" else StudentPolicy(net, max_steps=cfg.max_steps)
            policy.reset(obs, grasps, size)
        if cfg.kind == "teacher":
            feat = TeacherFeaturizer(n_grasps=model_cfg.get("n_grasps", 64), max_steps=cfg.max_steps,
                                     table_face=model_cfg.get("table_face", False))
            feat.reset(obs, grasps, size, obs.object_category)
        else:
            feat = StudentFeaturizer(window=model_cfg.get("window", 4), max_steps=cfg.max_steps)
        # the classical expert also names the candidate it drives the hand to: the labels of a
        # pointer-head teacher (learning.dagger.POINTER_KEYS)
        pointer_labels = cfg.kind == "teacher" and hasattr(expert, "grasp_aim")
        adopt = (pointer_labels and policy is not None and hasattr(expert, "adopt")
                 and getattr(policy.net, "pointer_head", None) is not None)
        # the pointer head's memory input (its previous gate and stage) is recorded as the
        # learner's own when it runs (at inference it sees its own decisions; fed the expert's,
        # it learned to keep a shut gate shut once it had missed the expert's switch); without a
        # learner, learning.dagger.previous_pointer takes the expert's from the labels
        rng = np.random.default_rng([seed, 7])
        steps, result, n_expert = [], None, 0
        with torch.no_grad():
            for _ in range(cfg.max_steps):
                f = feat(obs)
                if adopt:
                    f["ptr_prev"] = np.asarray(policy.pointer_state, np.float32)
                mine = None if policy is None else np.asarray(policy.act(obs), np.float32)
                if adopt and policy.last_pointer is not None:
                    # the expert takes the learner's candidate when it can reach it: its labels
                    # (stage, offset) then refer to the grasp the learner is driving to
                    expert.adopt(obs, policy.last_pointer)
                label = np.asarray(expert.act(obs), np.float32)
                f["label"] = label
                if pointer_labels:
                    f.update(self._pointer_label(obs, f, expert.grasp_aim, getattr(expert, "grasp_targets", None)))
                    f["ptr_free"] = self._free_label(obs, expert.hand_target)
                    f.update(self._lift_label(obs, getattr(expert, "lift_aim", None)))
                result, by_expert = self._mixed_step(task, steps, f, label, mine, beta, rng)
                n_expert += by_expert
                obs = result.observation
                if result.terminated or result.truncated:
                    break
        return self._labelled(steps, result, obj=obj, seed=seed, beta=beta, n_expert=n_expert, t0=t0)

    @staticmethod
    def _mixed_step(task, steps: list, f: dict, label: np.ndarray, mine, beta: float, rng) -> tuple:
        """Record step ``f`` and execute the expert's ``label`` w.p. ``beta`` (always when the
        learner's command ``mine`` is None, without drawing), else ``mine``. Returns the task's
        step result and whether the expert's command ran."""
        a = label if mine is None or rng.random() < beta else mine
        steps.append(f)
        return task.step(np.clip(a, -1.0, 1.0)), a is label

    @staticmethod
    def _labelled(steps: list, result, *, obj, seed, beta, n_expert, t0) -> dict:
        """``{"episode": per-key stacked steps (no "held": rebuilt from the images), "stats"}``
        of a labelled episode."""
        ep = {k: np.stack([s[k] for s in steps]) for k in steps[0] if k != "held"}
        success = bool(result is not None and result.success)
        stats = {"success": success, "steps": len(steps), "object": obj, "seed": seed, "beta": beta,
                 "expert_fraction": n_expert / max(1, len(steps)), "wall_s": time.perf_counter() - t0,
                 "reason": None if success else (result.failure_reason or "timeout")}
        if "est_on" in ep:
            stats["estimated_steps"] = int(ep["est_on"].sum())
        return {"episode": ep, "stats": stats}

    def _pointer_student_episode(self, seed: int, obj: str, beta: float, learner: bytes | None,
                                 model_cfg: dict) -> dict:
        """``episode`` for a pointer student (``StudentConfig.pointer``). The learner runs at
        every step behind ``EstimatedPosePolicy(hold="always")``, its command executed w.p.
        1 − β: what it sees then does not depend on who drives, so its features are recorded
        at every step (at β = 1 its weights are untrained and only its features serve). The
        oracle's labels are named among the candidates at the estimate (``_estimated_label``);
        ``est_on`` marks the steps with an estimate (before one, the estimator drives and
        nothing is trained on the step)."""
        import torch

        from learning.features import N_E, N_G, N_XI_TEACHER, candidate_pose, grasp_candidates, nearest_candidate
        from learning.policies import PointerStudentPolicy

        from ..bench.episode import get_task
        from ..grasps import grasps_for
        from ..policies.estimated import EstimatedPosePolicy
        from ..sim.objects import object_com

        cfg = self.cfg
        t0 = time.perf_counter()
        task = get_task(cfg.terrain, cfg.level, obj, cfg.max_steps, render_views=True)
        obs = task.reset(seed, object_name=obj)
        grasps = grasps_for(task.object_spec)
        size, com = task.object_spec.size, object_com(task.object_spec)
        inner = PointerStudentPolicy(self._net("student", model_cfg, learner), max_steps=cfg.max_steps)
        if cfg.labeler in ESTIMATOR_LABELERS:
            # the estimator labels: its plan is made on the very estimate the student sees
            policy = EstimatedPosePolicy(inner, inner.needs_estimate, hold="always", config=self._expert_config())
            expert = policy.estimator
        else:
            policy = EstimatedPosePolicy(inner, inner.needs_estimate, hold="always")
            expert = self._expert()
            expert.reset(obs, grasps, size, com=com)
        policy.reset(obs, grasps, size, com=com)
        n_grasps = inner.net.config.n_grasps
        n_xi = N_XI_TEACHER + int(inner.net.config.table_face)
        rng = np.random.default_rng([seed, 7])
        steps, result, n_expert = [], None, 0
        with torch.no_grad():
            for _ in range(cfg.max_steps):
                prev = np.asarray(inner.pointer_state, np.float32)
                mine = np.asarray(policy.act(obs), np.float32)
                f = {k: inner.last_student_features[k] for k in
                     ("img", "held_age", "tokens", "token_valid", "token_tau", "s", "xi")}
                tf = inner.last_features if policy.estimated else None
                f["est_on"] = np.float32(tf is not None)
                f["f_o"] = inner.featurizer.f_o
                for k, shape in (("e", (N_E,)), ("txi", (n_xi,)), ("G", (n_grasps, N_G)), ("G_mask", (n_grasps,))):
                    src = "xi" if k == "txi" else k
                    f[k] = np.zeros(shape, np.float32) if tf is None else np.asarray(tf[src], np.float32)
                if learner is not None:
                    f["ptr_prev"] = prev
                if cfg.labeler == "oracle" and learner is not None and inner.last_pointer is not None \
                        and tf is not None:
                    # the oracle takes the true-pose candidate nearest the learner's (estimated) one
                    G_true, m_true = grasp_candidates(obs, grasps, n_grasps)
                    j = nearest_candidate(G_true, m_true, candidate_pose(tf["G"][inner.last_pointer]))
                    if j >= 0:
                        expert.adopt(obs, j)
                label = np.asarray(policy.estimator_command if cfg.labeler in ESTIMATOR_LABELERS else expert.act(obs),
                                   np.float32)
                f["label"] = label
                f.update(self._estimated_label(obs, f, expert.grasp_aim, expert.grasp_targets))
                f["ptr_free"] = self._free_label(obs, expert.hand_target)
                f.update(self._lift_label(obs, expert.lift_aim))
                result, by_expert = self._mixed_step(task, steps, f, label, None if learner is None else mine,
                                                     beta, rng)
                n_expert += by_expert
                obs = result.observation
                if result.terminated or result.truncated:
                    break
        return self._labelled(steps, result, obj=obj, seed=seed, beta=beta, n_expert=n_expert, t0=t0)

    @staticmethod
    def _estimated_label(obs, f: dict, aim, targets) -> dict:
        """The pointer labels (``_pointer_label``'s keys) of a pointer student: the candidate
        at the estimate nearest the expert's grasp (``learning.features.nearest_candidate``;
        −1 when none is within 0.6 rad of its rotation, or no estimate yet), both stages'
        offsets of the expert's pre-grasp and grasp positions in that candidate's frame (the
        student's hand keeps the candidate's rotation; the offsets absorb the estimate's
        error where the views let the network see it)."""
        from learning.features import candidate_frame, nearest_candidate

        index, offset, stage = -1, np.zeros(3, np.float32), 0.0
        pair, valid = np.zeros(6, np.float32), np.zeros(2, np.float32)
        if aim is not None and targets is not None and f["est_on"] > 0.5:
            T_ab_inv = np.linalg.inv(obs.arm_base_world)
            T_pre, T_grasp = T_ab_inv @ targets[1], T_ab_inv @ targets[2]
            k = nearest_candidate(f["G"], f["G_mask"], T_grasp)
            if k >= 0:
                R, p = candidate_frame(f["G"][k])
                pair = np.concatenate([R.T @ (T_pre[:3, 3] - p), R.T @ (T_grasp[:3, 3] - p)]).astype(np.float32)
                valid[:] = 1.0
                index, stage = k, float(aim[2] == "grasp")
                offset = pair[3:6] if stage else pair[0:3]
        return {"ptr_index": np.int64(index), "ptr_offset": np.asarray(offset, np.float32),
                "ptr_stage": np.float32(stage), "ptr_pair": pair, "ptr_pair_valid": valid}

    @staticmethod
    def _pointer_label(obs, f: dict, aim, targets=None) -> dict:
        """``ptr_index`` (−1: none), ``ptr_offset`` (3) [m], ``ptr_stage`` (0 pre-grasp, 1 grasp)
        of one step, and ``ptr_pair`` (6) [m] / ``ptr_pair_valid`` (2): both stages' offsets
        (pre-grasp, grasp) from the expert's ``grasp_targets`` (``learning.dagger.POINTER_KEYS``)."""
        from learning.features import pointer_offset

        index, offset, stage = -1, np.zeros(3, np.float32), 0.0
        pair, valid = np.zeros(6, np.float32), np.zeros(2, np.float32)
        if aim is not None and aim[0] < len(f["G_mask"]) and f["G_mask"][aim[0]] > 0.5:
            T_ab_inv = np.linalg.inv(obs.arm_base_world)
            o = pointer_offset(f["G"][aim[0]], T_ab_inv @ aim[1])
            if o is not None:  # None: the target is not in that candidate's rotation
                index, offset, stage = aim[0], o, float(aim[2] == "grasp")
                if targets is not None and targets[0] == index:
                    for i, T in enumerate(targets[1:]):
                        o_i = pointer_offset(f["G"][index], T_ab_inv @ T)
                        if o_i is not None:
                            pair[3 * i:3 * i + 3], valid[i] = o_i, 1.0
        return {"ptr_index": np.int64(index), "ptr_offset": offset, "ptr_stage": np.float32(stage),
                "ptr_pair": pair, "ptr_pair_valid": valid}

    @staticmethod
    def _lift_label(obs, aim) -> dict:
        """``lift_anchor`` (9), ``lift_target`` (9), ``lift_valid`` of one step from the expert's
        ``lift_aim`` (``learning.dagger.LIFT_KEYS``; zeros outside its lift)."""
        from learning.features import anchor_row, lift_label

        if aim is None:
            return {"lift_anchor": np.zeros(9, np.float32), "lift_target": np.zeros(9, np.float32),
                    "lift_valid": np.float32(0.0)}
        T_ab_inv = np.linalg.inv(obs.arm_base_world)
        anchor, target = T_ab_inv @ aim[0], T_ab_inv @ aim[1]
        return {"lift_anchor": anchor_row(anchor), "lift_target": lift_label(anchor, target),
                "lift_valid": np.float32(1.0)}

    @staticmethod
    def _free_label(obs, T_world_target) -> np.ndarray:
        """(9,) the pose the expert moved the hand's goal toward, arm-base frame: position,
        first two rotation columns (the accumulated goal where it held it still)."""
        from controllers.model import rpy_to_matrix

        if T_world_target is None:
            p, R = np.asarray(obs.ee_goal[:3], float), rpy_to_matrix(*obs.ee_goal[3:])
        else:
            T = np.linalg.inv(obs.arm_base_world) @ T_world_target
            p, R = T[:3, 3], T[:3, :3]
        return np.concatenate([p, R[:, 0], R[:, 1]]).astype(np.float32)

    # -- PPO rollouts -----------------------------------------------------------------------
    def _env_reset(self, model_cfg: dict, labels: bool = True):
        """The next PPO episode; with ``labels`` (the Gaussian PPO) also the oracle that labels
        it and the featurizer of the network's config ``model_cfg``."""
        from learning.features import TeacherFeaturizer

        env = self._env
        if not hasattr(self, "_ppo_objects"):
            self._ppo_objects = graspable_objects(self.cfg.objects)
            self._ppo_rng = np.random.default_rng([self.cfg.seed, self.id, 11, *self._ppo_start])
        obj = self._ppo_objects[int(self._ppo_rng.integers(len(self._ppo_objects)))]
        env.reset(options={"object": obj})
        u = env.unwrapped
        if labels:
            self._oracle = self._expert()
            self._oracle.reset(u.task_observation, u.grasps, u.task.object_spec.size)
            self._feat = TeacherFeaturizer(n_grasps=model_cfg.get("n_grasps", 64), max_steps=self.cfg.max_steps,
                                           table_face=model_cfg.get("table_face", False))
            self._feat.reset(u.task_observation, u.grasps, u.task.object_spec.size,
                             u.task_observation.object_category)
        self._ret = 0.0
        self._len = 0

    def ppo_chunk(self, state: bytes, model_cfg: dict, T: int, start: int = 0) -> dict:
        """``T`` env steps of the PPO rollout. ``start``: the update count when this worker's
        first chunk was asked for; a resumed run's workers draw other episodes and decisions than
        the run's first chunks did (0: the draws of a fresh run)."""
        import gymnasium as gym
        import torch

        from learning.policies import as_batch

        from ..task import env as _env  # noqa: F401  (registers the id)

        cfg = self.cfg
        net = self._net("teacher", model_cfg, state)
        gaussian = net.pointer_head is None
        if self._env is None:
            self._env = gym.make("devigrasp/DeViGrasp-v0", terrain=cfg.terrain, level="none",
                                 objects=cfg.objects, max_steps=cfg.max_steps)
            u = self._env.unwrapped
            u.task.config = replace(u.task.config, render_views=False)  # the teacher reads no views
            self._ppo_start = [start] if start else []
            self._env.reset(seed=cfg.seed * 1000 + self.id + 1 + 100_003 * start,
                            options={"object": graspable_objects(cfg.objects)[0]})
            self._env_reset(model_cfg, labels=gaussian)
        if not gaussian:
            return self._pointer_chunk(net, model_cfg, T)
        u = self._env.unwrapped
        keys = ("obs", "actions", "logp", "values", "rewards", "dones", "timeouts", "timeout_values", "labels")
        buf = {k: [] for k in keys}
        finished = []
        with torch.no_grad():
            for _ in range(T):
                f = self._feat(u.task_observation)
                b = as_batch(f)
                dist = net.distribution(b)
                a = dist.sample()[0]
                logp = float(dist.log_prob(a).sum())
                v = float(net.value(b)[0])
                label = np.asarray(self._oracle.act(u.task_observation), np.float32)
                _, r, term, trunc, info = self._env.step(np.clip(a.numpy(), -1.0, 1.0))
                self._ret += r
                self._len += 1
                tv = 0.0
                if trunc and not term:
                    tv = float(net.value(as_batch(self._feat(u.task_observation)))[0])
                for k, x in zip(keys, (f, a.numpy(), logp, v, r, float(term or trunc), float(trunc and not term), tv, label)):
                    buf[k].append(x)
                if term or trunc:
                    finished.append({"return": self._ret, "steps": self._len, "success": bool(info.get("success"))})
                    self._env_reset(model_cfg)
            last_value = float(net.value(as_batch(self._feat(u.task_observation)))[0])
        out = {k: np.asarray(buf[k], np.float32) for k in keys if k != "obs"}
        out["obs"] = {k: np.stack([o[k] for o in buf["obs"]]).astype(np.float32) for k in buf["obs"][0]}
        out["last_value"] = last_value
        out["finished"] = finished
        return out

    def _pointer_chunk(self, net, model_cfg: dict, T: int) -> dict:
        """PPO rollout of a pointer-head teacher: ``TeacherPolicy`` draws the gate and the
        candidate (``explore``), the rest of its command deterministic; no expert labels
        (``learning.ppo.DecisionPPO`` anchors to the starting network instead)."""
        import torch

        from learning.dagger import TEACHER_KEYS
        from learning.policies import TeacherPolicy, as_batch
        from learning.ppo import DECISION_KEYS, decision_log_prob

        cfg, u = self.cfg, self._env.unwrapped
        pol = getattr(self, "_ppo_policy", None)
        if pol is None or pol.net is not net:
            pol = self._ppo_policy = TeacherPolicy(net)
            pol.explore = np.random.default_rng([cfg.seed, self.id, 13, *self._ppo_start])
            pol.gate_temperature, pol.pointer_temperature = cfg.ppo.gate_temperature, cfg.ppo.pointer_temperature
            pol.reset(u.task_observation, u.grasps, u.task.object_spec.size)
        keys = ("logp", "values", "rewards", "dones", "timeouts", "timeout_values")
        buf = {k: [] for k in keys}
        obs_rows, finished = [], []
        with torch.no_grad():
            for _ in range(T):
                a = pol.act(u.task_observation)
                row = {k: pol.last_features[k] for k in TEACHER_KEYS}
                row.update({k: pol.last_decision[k] for k in DECISION_KEYS})
                b = as_batch(row)
                logp = float(decision_log_prob(net, b, pol.gate_temperature, pol.pointer_temperature)[0][0])
                v = float(net.value(b)[0])
                _, r, term, trunc, info = self._env.step(np.clip(a, -1.0, 1.0))
                self._ret += r
                self._len += 1
                tv = 0.0
                if trunc and not term:
                    tv = float(net.value(as_batch(pol.featurizer(u.task_observation)))[0])
                for k, x in zip(keys, (logp, v, r, float(term or trunc), float(trunc and not term), tv)):
                    buf[k].append(x)
                obs_rows.append(row)
                if term or trunc:
                    finished.append({"return": self._ret, "steps": self._len, "success": bool(info.get("success"))})
                    self._env_reset(model_cfg, labels=False)
                    pol.reset(u.task_observation, u.grasps, u.task.object_spec.size)
            last_value = float(net.value(as_batch(pol.featurizer(u.task_observation)))[0])
        out = {k: np.asarray(buf[k], np.float32) for k in keys}
        stacked = {k: np.stack([o[k] for o in obs_rows]) for k in obs_rows[0]}
        out["obs"] = {k: (v if v.dtype.kind in "iu" else v.astype(np.float32)) for k, v in stacked.items()}
        out["last_value"] = last_value
        out["finished"] = finished
        return out


def _worker_main(conn, cfg_dict: dict, worker_id: int) -> None:
    w = Worker(TrainConfig.from_dict(cfg_dict), worker_id)
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            break  # the parent is gone (it exited or was interrupted): nothing left to serve
        if msg is None:
            break
        name, kwargs = msg
        try:
            conn.send(("ok", getattr(w, name)(**kwargs)))
        except Exception as exc:  # noqa: BLE001  (hand any error to the parent, keep serving)
            import traceback

            conn.send(("error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"))


class WorkerGroup:
    """``n`` spawned workers (or this process for ``n <= 1``); ``map(calls)`` runs
    ``(method, kwargs)`` calls on whichever worker is free, results in call order."""

    def __init__(self, cfg: TrainConfig, n: int):
        self.n = max(1, int(n))
        self.local = Worker(cfg) if self.n == 1 else None
        self.procs, self.conns = [], []
        if self.n > 1:
            ctx = mp.get_context("spawn")
            for i in range(self.n):
                parent, child = ctx.Pipe()
                p = ctx.Process(target=_worker_main, args=(child, cfg.to_dict(), i), daemon=True)
                p.start()
                self.procs.append(p)
                self.conns.append(parent)

    def map(self, calls, on_result=None) -> list:
        if self.local is not None:
            out = []
            for name, kw in calls:
                out.append(getattr(self.local, name)(**kw))
                if on_result:
                    on_result(out[-1])
            return out
        results = [None] * len(calls)
        pending = list(enumerate(calls))
        busy = {}
        for conn in self.conns:
            if pending:
                i, c = pending.pop(0)
                conn.send(c)
                busy[conn] = i
        while busy:
            for conn in wait(list(busy)):
                status, value = conn.recv()
                i = busy.pop(conn)
                if status == "error":
                    raise RuntimeError(f"training worker failed: {value}")
                results[i] = value
                if on_result:
                    on_result(value)
                if pending:
                    j, c = pending.pop(0)
                    conn.send(c)
                    busy[conn] = j
        return results

    def each(self, name: str, kwargs_list) -> list:
        """One call per worker (worker ``i`` gets ``kwargs_list[i]``): sticky state (PPO envs)."""
        if self.local is not None:
            return [getattr(self.local, name)(**kwargs_list[0])]
        for conn, kw in zip(self.conns, kwargs_list):
            conn.send((name, kw))
        out = []
        for conn in self.conns:
            status, value = conn.recv()
            if status == "error":
                raise RuntimeError(f"training worker failed: {value}")
            out.append(value)
        return out

    def close(self) -> None:
        for conn in self.conns:
            try:
                conn.send(None)
            except (BrokenPipeError, OSError):
                pass
        for p in self.procs:
            p.join(timeout=5)
            if p.is_alive():
                p.terminate()


# ------------------------------------------------------------------------------------- logs

LOG_FIELDS = ("time_s", "phase", "iteration", "episodes", "env_steps", "dataset_steps", "beta",
              "success_rate", "mean_return", "mean_length", "loss", "value", "surrogate", "bc",
              "approx_kl", "std", "collect_s", "train_s", "env_steps_per_s", "samples_per_s")


class RunLog:
    def __init__(self, path: Path):
        self.path = path
        new = not path.exists()
        self.f = path.open("a", newline="")
        self.w = csv.DictWriter(self.f, fieldnames=LOG_FIELDS, extrasaction="ignore")
        if new:
            self.w.writeheader()

    def row(self, **kw) -> None:
        self.w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in kw.items()})
        self.f.flush()

    def close(self) -> None:
        self.f.close()


def plot_curves(log_csv: Path, out_png: Path) -> Path | None:
    """Learning curves from ``log.csv``: loss and success rate per phase over env steps."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    rows = list(csv.DictReader(log_csv.open()))
    if not rows:
        return None
    fig = Figure(figsize=(9, 3.4), dpi=100)
    FigureCanvasAgg(fig)
    panels = [("loss", "BC / MSE loss (PPO: BC or anchor)", True), ("success_rate", "rollout SR (%)", False),
              ("mean_return", "PPO mean return", False)]
    for j, (key, title, logy) in enumerate(panels):
        ax = fig.add_subplot(1, 3, j + 1)
        for phase in dict.fromkeys(r["phase"] for r in rows):
            pts = [(float(r["env_steps"]), float(r[key])) for r in rows if r["phase"] == phase and r.get(key)]
            if pts:
                x, y = zip(*pts)
                ax.plot(x, y, marker="o", ms=3, label=phase)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("env steps", fontsize=8)
        if logy and any(float(r["loss"]) > 0 for r in rows if r.get("loss")):
            ax.set_yscale("log")
        ax.tick_params(labelsize=7)
        if ax.lines:
            ax.legend(fontsize=7)
        else:
            ax.text(0.5, 0.5, "no PPO phase in this run" if key == "mean_return" else "no data yet",
                    ha="center", va="center", transform=ax.transAxes, fontsize=8, color="0.4")
            ax.set_xticks([])
            ax.set_yticks([])
    fig.tight_layout()
    fig.savefig(out_png)
    return out_png


# ------------------------------------------------------------------------------------ data

def save_episodes(path: Path, episodes: list[dict]) -> None:
    """Episodes as one compressed npz (fields concatenated, lengths kept), written to a
    temporary file and renamed (an interrupt never leaves a truncated file under ``path``)."""
    if not episodes:
        return
    path = Path(path)
    keys = list(episodes[0])
    arrays = {k: np.concatenate([e[k] for e in episodes]) for k in keys}
    arrays["_lengths"] = np.array([len(e["label"]) for e in episodes])
    tmp = path.with_name(path.name + ".part")
    with open(tmp, "wb") as fh:
        np.savez_compressed(fh, **arrays)
    os.replace(tmp, path)


def load_episodes(path: Path) -> list[dict]:
    with np.load(path) as z:
        lengths = z["_lengths"]
        cuts = np.cumsum(lengths)[:-1]
        fields = {k: np.split(z[k], cuts) for k in z.files if k != "_lengths"}
    return [{k: fields[k][i] for k in fields} for i in range(len(lengths))]


# -------------------------------------------------------------------------------- training

class Trainer:
    def __init__(self, cfg: TrainConfig, out: Path, workers: int = 1, device: str = "cpu",
                 resume: bool = False, progress: bool = True, command: str | None = None):
        import torch

        from learning import checkpoint as ckpt
        from learning.dagger import Aggregate

        self.cfg, self.out, self.device, self.progress = cfg, Path(out), device, progress
        self.command = command
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / "data").mkdir(exist_ok=True)
        state_json = self.out / "state.json"
        if state_json.exists() and not resume:
            raise ValueError(f"{self.out} holds a run already: pass --resume to continue it, or another --out")
        torch.manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)
        if cfg.init_checkpoint:
            self.net = ckpt.load(resolve_checkpoint(cfg.init_checkpoint), cfg.kind)[0].to(device)
        else:
            model_cfg = dict(cfg.model)
            if cfg.kind == "teacher" and cfg.ppo.iterations:
                model_cfg.setdefault("init_log_std", cfg.ppo.init_log_std)
            teacher = None
            if cfg.pointer_init:
                teacher = ckpt.load(resolve_checkpoint(cfg.pointer_init), "teacher")[0]
                model_cfg["pointer"] = {**teacher.config.to_dict(), **model_cfg["pointer"]}
            self.net = ckpt.build(cfg.kind, model_cfg)
            if teacher is not None:
                from learning.student import init_pointer_from_teacher

                init_pointer_from_teacher(self.net, teacher)
            self.net = self.net.to(device)
        self.model_cfg = self.net.config.to_dict()
        self.opt = torch.optim.Adam(self.net.parameters(), lr=cfg.dagger.learning_rate)
        self.data = Aggregate(cfg.dagger.max_dataset_steps)
        self.state = {"phase": "dagger", "iteration": 0, "env_steps": 0, "episodes": 0, "wall_s": 0.0,
                      "ppo_updates": 0, "bc_coef": cfg.ppo.bc_coef}
        if resume and state_json.exists():
            self._load_state()
            self._extend_finished_run()
        (self.out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2) + "\n")
        self.log = RunLog(self.out / "log.csv")
        self.group = WorkerGroup(cfg, workers)
        self.t0 = time.perf_counter() - self.state["wall_s"]

    # -- state ------------------------------------------------------------------------------
    def _save_state(self, extra: dict | None = None) -> None:
        import torch

        self.state["wall_s"] = time.perf_counter() - self.t0
        st = {"model": self.net.state_dict(), "opt": self.opt.state_dict()}
        if getattr(self, "ppo", None) is not None:
            st["ppo_opt"] = self.ppo.opt.state_dict()
            self.state["bc_coef"] = self.ppo.bc_coef
            self.state["ppo_updates"] = self.ppo.updates
        torch.save(st, self.out / "state.pt")
        (self.out / "state.json").write_text(json.dumps({**self.state, **(extra or {})}, indent=2) + "\n")

    def _load_state(self) -> None:
        import torch

        self.state.update(json.loads((self.out / "state.json").read_text()))
        st = torch.load(self.out / "state.pt", map_location=self.device, weights_only=True)
        self.net.load_state_dict(st["model"])
        self.opt.load_state_dict(st["opt"])
        self._ppo_opt_state = st.get("ppo_opt")
        for p in sorted((self.out / "data").glob("iter_*.npz")):
            self.data.extend(load_episodes(p))
        self.rng = np.random.default_rng([self.cfg.seed, self.state["iteration"], self.state["ppo_updates"]])

    def _extend_finished_run(self) -> None:
        """A finished run resumed with a config that asks for more (DAgger iterations before any
        PPO update, or PPO updates) goes on from where it stopped."""
        st, cfg = self.state, self.cfg
        if st["phase"] != "done":
            return
        if st["iteration"] < cfg.dagger.iterations and st["ppo_updates"] == 0:
            st["phase"] = "dagger"
        elif cfg.kind == "teacher" and st["ppo_updates"] < cfg.ppo.iterations:
            st["phase"] = "ppo"

    def _checkpoint(self, figures: dict) -> Path:
        from learning import checkpoint as ckpt

        meta = {"command": self.command, "train_config": self.cfg.to_dict(), "phase": self.state["phase"],
                "dagger_iterations": self.state["iteration"], "ppo_updates": self.state["ppo_updates"],
                "env_steps": self.state["env_steps"], "episodes": self.state["episodes"],
                "dataset_steps": self.data.n_steps, "wall_s": round(time.perf_counter() - self.t0, 1),
                "figures": {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                            for k, v in figures.items()},
                "note": "rollout SR is measured during training (mixture rollouts while beta > 0, exploring ones in PPO); "
                        "bench it with devigrasp bench for the real figure"}
        return ckpt.save(self.out / f"{self.cfg.kind}.pt", self.cfg.kind, self.net, meta)

    # -- loops ------------------------------------------------------------------------------
    def _objects(self) -> list[str]:
        return graspable_objects(self.cfg.objects)

    def _bar(self, total, desc):
        from tqdm import tqdm

        return tqdm(total=total, desc=desc, disable=not self.progress, leave=False, dynamic_ncols=True)

    def run_dagger(self) -> dict:
        from learning.dagger import beta_schedule, train_pointer_student, train_student, train_teacher_bc

        cfg, d = self.cfg, self.cfg.dagger
        objects = self._objects()
        figures = {}
        while self.state["phase"] == "dagger" and self.state["iteration"] < d.iterations:
            it = self.state["iteration"]
            beta = beta_schedule(it, d.beta0, d.decay)
            learner = _state_bytes(self.net) if beta < 1.0 else None
            calls = []
            for k in range(d.episodes):
                seed = cfg.seed_offset + cfg.seed * 1_000_000 + it * 10_000 + k
                obj = objects[int(np.random.default_rng(seed).integers(len(objects)))]
                calls.append(("episode", {"seed": seed, "obj": obj, "beta": beta, "learner": learner,
                                          "model_cfg": self.model_cfg}))
            t0 = time.perf_counter()
            bar = self._bar(d.episodes, f"dagger {it} collect (β={beta:.2f})")
            results = self.group.map(calls, on_result=lambda r, bar=bar: bar.update(1))
            bar.close()
            collect_s = time.perf_counter() - t0
            episodes = [r["episode"] for r in results]
            stats = [r["stats"] for r in results]
            save_episodes(self.out / "data" / f"iter_{it:03d}.npz", episodes)
            self.data.extend(episodes)
            n_steps = sum(s["steps"] for s in stats)
            self.state["env_steps"] += n_steps
            self.state["episodes"] += len(stats)
            t1 = time.perf_counter()
            for g in self.opt.param_groups:
                g["lr"] = d.learning_rate
            self.net.train()
            n_batches = (self.data.n_steps // d.batch + 1) if cfg.kind == "teacher" else math.ceil(len(self.data) / d.batch)
            bar = self._bar(d.epochs * n_batches, f"dagger {it} train")
            samples = [0]

            def on_batch(loss, n, bar=bar, samples=samples):
                samples[0] += n
                bar.update(1)
                bar.set_postfix(loss=f"{loss:.4f}")

            if cfg.kind == "teacher":
                losses = train_teacher_bc(self.net, self.data, self.opt, epochs=d.epochs, batch_size=d.batch,
                                          rng=self.rng, device=self.device, on_batch=on_batch)
            else:
                fit = train_pointer_student if self.net.pointer_net is not None else train_student
                losses = fit(self.net, self.data, self.opt, epochs=d.epochs, batch_episodes=d.batch,
                             rng=self.rng, device=self.device, on_batch=on_batch)
            bar.close()
            self.net.eval()
            train_s = time.perf_counter() - t1
            sr = 100.0 * float(np.mean([s["success"] for s in stats]))
            last = float(np.mean(losses[-max(1, n_batches):])) if losses else float("nan")
            figures = {"dagger_rollout_SR": sr, "dagger_beta": beta, "dagger_loss": last}
            self.log.row(time_s=time.perf_counter() - self.t0, phase="dagger", iteration=it,
                         episodes=self.state["episodes"], env_steps=self.state["env_steps"],
                         dataset_steps=self.data.n_steps, beta=beta, success_rate=sr,
                         mean_length=float(np.mean([s["steps"] for s in stats])), loss=last,
                         collect_s=collect_s, train_s=train_s, env_steps_per_s=n_steps / collect_s,
                         samples_per_s=samples[0] / max(train_s, 1e-9))
            self.state["iteration"] = it + 1
            self._save_state()
            self._checkpoint(figures)
            plot_curves(self.out / "log.csv", self.out / "curves.png")
            print(f"dagger {it}: β={beta:.2f} rollout SR {sr:.0f}% over {len(stats)} episodes, "
                  f"loss {last:.4f}, dataset {self.data.n_steps} steps, collect {collect_s:.0f} s "
                  f"({n_steps / collect_s:.1f} env steps/s), train {train_s:.0f} s", flush=True)
        if self.state["phase"] == "dagger":
            self.state["phase"] = "ppo" if (cfg.kind == "teacher" and cfg.ppo.iterations) else "done"
            self._save_state()
        return figures

    def run_ppo(self) -> dict:
        import torch

        from learning.ppo import PPO, DecisionPPO, gae

        cfg, p = self.cfg, self.cfg.ppo
        pc = PPOConfig(**{k: getattr(p, k) for k in PPOConfig.__dataclass_fields__})  # drop train-only fields
        gen = torch.Generator().manual_seed(cfg.seed)
        pointer = self.net.config.head == "pointer"
        if pointer:
            # PPO on the pointer head's decisions, anchored to the network PPO started from
            # (kept in ppo_ref.pt so that --resume anchors to the same one)
            from learning import checkpoint as ckpt

            ref_path = self.out / "ppo_ref.pt"
            if not ref_path.exists():
                ckpt.save(ref_path, "teacher", self.net, {"note": "the network PPO fine-tuning started from"})
            self.ppo = DecisionPPO(self.net, ckpt.load(ref_path, "teacher")[0].to(self.device), pc, gen)
        else:
            self.ppo = PPO(self.net, pc, gen)
        self.ppo.updates = self.state["ppo_updates"]
        self.ppo.bc_coef = self.state["bc_coef"]
        if getattr(self, "_ppo_opt_state", None):
            self.ppo.opt.load_state_dict(self._ppo_opt_state)
        if self.state["ppo_updates"] == 0 and not pointer:
            with torch.no_grad():
                self.net.log_std.fill_(p.init_log_std)
        figures, recent = {}, []
        bar = self._bar(p.iterations, "ppo")
        bar.update(self.state["ppo_updates"])
        while self.state["ppo_updates"] < p.iterations:
            t0 = time.perf_counter()
            state = _state_bytes(self.net)
            chunks = self.group.each("ppo_chunk", [{"state": state, "model_cfg": self.model_cfg,
                                                    "T": p.steps_per_worker,
                                                    "start": self.state["ppo_updates"]}] * self.group.n)
            collect_s = time.perf_counter() - t0
            t1 = time.perf_counter()

            def cat(key, chunks=chunks):
                return np.stack([c[key] for c in chunks], axis=1)  # (T, E)

            adv, ret = gae(cat("rewards"), cat("values"), cat("dones"), np.array([c["last_value"] for c in chunks]),
                           p.gamma, p.lam, cat("timeouts"), cat("timeout_values"))
            T, E = adv.shape

            def flat(a, T=T, E=E):
                return torch.from_numpy(np.ascontiguousarray(a.reshape(T * E, *a.shape[2:]))).to(self.device)

            obs = {k: flat(np.stack([c["obs"][k] for c in chunks], axis=1)) for k in chunks[0]["obs"]}
            batch = {"obs": obs, "logp": flat(cat("logp")), "values": flat(cat("values")),
                     "advantages": flat(adv), "returns": flat(ret)}
            if not pointer:
                batch.update(actions=flat(cat("actions")), labels=flat(cat("labels")))
            self.net.train()
            stats = self.ppo.update(batch)
            self.net.eval()
            train_s = time.perf_counter() - t1
            finished = [f for c in chunks for f in c["finished"]]
            recent = (recent + finished)[-50:]
            self.state["ppo_updates"] = self.ppo.updates
            self.state["env_steps"] += T * E
            self.state["episodes"] += len(finished)
            sr = 100.0 * float(np.mean([f["success"] for f in recent])) if recent else float("nan")
            mret = float(np.mean([f["return"] for f in recent])) if recent else float("nan")
            figures = {"ppo_recent_SR": sr, "ppo_recent_return": mret, "ppo_recent_episodes": len(recent)}
            self.log.row(time_s=time.perf_counter() - self.t0, phase="ppo", iteration=self.ppo.updates,
                         episodes=self.state["episodes"], env_steps=self.state["env_steps"], success_rate=sr,
                         mean_return=mret, mean_length=float(np.mean([f["steps"] for f in recent])) if recent else "",
                         loss=stats.get("bc", stats.get("anchor", float("nan"))), value=stats["value"],
                         surrogate=stats["surrogate"],
                         bc=stats.get("bc", ""), approx_kl=stats["approx_kl"], std=stats["std"],
                         collect_s=collect_s, train_s=train_s, env_steps_per_s=T * E / collect_s,
                         samples_per_s=T * E * p.epochs / max(train_s, 1e-9))
            bar.update(1)
            bar.set_postfix(SR=f"{sr:.0f}", ret=f"{mret:.1f}")
            if self.ppo.updates % 5 == 0 or self.ppo.updates == p.iterations:
                self._save_state()
                self._checkpoint(figures)
                plot_curves(self.out / "log.csv", self.out / "curves.png")
        bar.close()
        self.state["phase"] = "done"
        self._save_state()
        return figures

    def run(self) -> Path:
        try:
            figures = self.run_dagger()
            if self.state["phase"] == "ppo":
                figures.update(self.run_ppo())
            path = self._checkpoint(figures)
            plot_curves(self.out / "log.csv", self.out / "curves.png")
            return path
        finally:
            self.group.close()
            self.log.close()


# --------------------------------------------------------------------------------------- CLI

def add_arguments(p) -> None:
    p.add_argument("kind", choices=KINDS, help="which model to train")
    p.add_argument("--config", required=True, help="JSON training config (see configs/)")
    p.add_argument("--out", required=True, help="output folder (checkpoint, log.csv, curves.png)")
    p.add_argument("--workers", type=int, default=1, help="rollout processes (1: in this process)")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help="device of the gradient steps")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def main(args) -> int:
    try:
        import torch
    except ImportError:
        print("devigrasp train needs torch: pip install -e '.[learn]'", file=sys.stderr)
        return 2
    if args.device == "cuda" and not torch.cuda.is_available():
        raise ValueError("--device cuda but torch sees no CUDA device")
    cfg = load_config(args.config, args.kind)
    if args.workers < 1:
        raise ValueError("--workers must be >= 1")
    command = (f"devigrasp train {args.kind} --config {args.config} --out {args.out} "
               f"--workers {args.workers} --device {args.device}" + (" --resume" if args.resume else ""))
    trainer = Trainer(cfg, Path(args.out), workers=args.workers, device=args.device, resume=args.resume,
                      progress=not args.no_progress, command=command)
    path = trainer.run()
    print(f"wrote {path} (+ {Path(path).with_suffix('.json').name}), {Path(args.out) / 'log.csv'}, "
          f"{Path(args.out) / 'curves.png'}")
    return 0
