"""Rollout workers: processes that own a ``GraspTask`` / the Gymnasium env and return labelled
episodes (DAgger) or PPO chunks.

``--workers N`` processes (spawned; each owns one world and uses one torch thread);
``--workers 1`` runs everything in this process.
"""

from __future__ import annotations

import io
import json
import multiprocessing as mp
import sys
import time
from dataclasses import replace
from multiprocessing.connection import wait

import numpy as np

from .config import ESTIMATOR_LABELERS, TrainConfig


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
