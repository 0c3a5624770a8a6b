"""Learned policies behind the classical policy's interface, for ``devigrasp bench``.

``load_policy(name, checkpoint)`` returns an object with ``reset(obs, grasps, object_size)``
and ``act(obs) -> np.ndarray (9,)`` (normalized command), exactly what
``devigrasp.bench.episode.run_task_episode`` drives. ``obs`` is read by attribute (the fields of
``devigrasp.task.StepObservation``; see ``learning.features``), so nothing here imports the
simulator. Names: ``teacher``; ``student`` (any student); ``student-<variant>`` (``cnn``,
``thm``, ``tma``: the checkpoint must hold that variant with the paper's direct head);
``student-ga-<variant>`` (that variant with the pointer head, ``StudentConfig.pointer``: the
grasp attention of the ablation's "+ GA" rows).

Inference runs with one torch thread (the bench runs one process per core) and no gradient;
loaded networks are cached per checkpoint file and modification time.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from . import checkpoint as ckpt
from .features import (
    StudentFeaturizer,
    TeacherFeaturizer,
    anchor_row,
    candidate_frame,
    lift_command,
    pointer_command,
    rpy_matrix,
    rotation_angle,
    rotation_from_6d,
    target_command,
)
from .teacher import CLOSE_RULES, STAGE_RULES

_CACHE: dict = {}


def as_batch(features: dict, keys=None, device="cpu") -> dict:
    """One step's feature dict → tensors with a leading batch axis of 1."""
    out = {}
    for k, v in features.items():
        if keys is not None and k not in keys:
            continue
        a = np.asarray(v)
        t = torch.from_numpy(a if a.dtype in (np.uint8, np.bool_) else a.astype(np.float32))
        out[k] = t.unsqueeze(0).to(device)
    return out


class TeacherPolicy:
    """The privileged teacher: deterministic mean action of the PPO/BC network; with a
    pointer head (``learning.teacher``), the hand's part of it toward the attention's first
    candidate while the gate is open, with hysteresis (``switch_ratio``); ``last_pointer``
    records the candidate, or None."""

    name = "teacher"
    switch_ratio = 2.0
    """Pointer head: the hand leaves its candidate for the attention's new argmax only when
    that one's weight is at least this many times the current one's."""
    stage_rule: str | None = None
    """Pointer head: how the stage switches from the pre-grasp to the final advance (None:
    the checkpoint's ``TeacherConfig.stage_rule``). ``"learned"``: ``σ(stage) > ½`` at every
    step. ``"latch"``: the same, but once on it stays on while the gate stays open on the
    same candidate (the expert never returns to its pre-grasp without a retreat).
    ``"arrive"``: ``"latch"``, and it also switches on when the hand stands at the pointed
    pre-grasp: the goal within 1 mm of it and the measured hand within ``arrive_tolerance``,
    the classical expert's own rule (the learned stage rarely switches)."""
    arrive_tolerance = (0.016, 0.24)
    """``stage_rule="arrive"``: position [m] and rotation [rad] tolerance (the classical
    policy's twice ``position_tolerance`` and ``rotation_tolerance``)."""
    close_rule: str | None = None
    """Pointer head: when the jaws close (None: the checkpoint's ``TeacherConfig.close_rule``).
    ``"learned"``: the head's gripper command at every step. ``"arrive"``: also when, in the
    grasp stage on the same candidate, the goal is within 1 mm of the pointed grasp and the
    measured hand within ``close_tolerance`` of it (or within ``arrive_tolerance`` and
    stalled for 3 steps: a jaw on the object), the classical expert's CLOSE test; the jaws
    then stay shut, the hand holds the grasp for ``close_steps`` and the lift follows with the
    gate shut (the direct head's command, jaws shut) until the jaws close on nothing, when
    they open and the head decides again (a learned gripper command can stay open with the
    hand at the grasp)."""
    close_tolerance = (0.008, 0.12)
    """``close_rule="arrive"``: the tight test's position [m] and rotation [rad] tolerance
    (the classical ``position_tolerance`` and ``rotation_tolerance``)."""
    hold_open = False
    """``close_rule="arrive"``: in the grasp stage the jaws stay at least as open as the head
    commanded at the pre-grasp (the head's own command shuts them gradually on the way in,
    which on an estimated target lands a jaw on the object's top). On for the teacher on an
    estimated pose (``devigrasp.policies.estimated``); off by default: on the true pose it
    makes no measured difference."""
    close_steps = 3
    close_command = -0.5
    """``close_rule="arrive"``: the gripper command while the jaws are latched shut: 2 N·m of
    the task's 4 N·m bound (``controllers.command.gripper_torque``), the squeeze the shipped
    checkpoint was trained and benched with before the command's magnitude set the force."""

    explore = None
    """PPO rollouts of a pointer head (``devigrasp.training``): a ``numpy.random.Generator`` that
    draws the two decisions PPO fine-tunes, the gate and the candidate it opens on
    (``_sample_decisions``); None (inference): both deterministic, as trained. Everything else
    (offsets, stage and close rules, the lift) stays the deterministic network's."""
    gate_temperature = 2.0
    pointer_temperature = 0.5
    """``explore``: the temperatures of the gate's and the candidate's distributions."""

    def __init__(self, net, doc: dict | None = None):
        self.net = net.eval()
        self.doc = doc or {}
        self.featurizer = TeacherFeaturizer(n_grasps=net.config.n_grasps, table_face=net.config.table_face)
        self.log: list[str] = []
        self.last_alpha = None
        self.last_pointer = None
        self._last_stage = False
        self._closed = 0
        self._hand_hist: list = []
        self._anchor = None
        self._open = None
        self.last_decision = None

    def reset(self, obs, grasps, object_size, com=None) -> None:
        self.featurizer.reset(obs, grasps, object_size, getattr(obs, "object_category", ""))
        self.log = []
        self.last_pointer = None
        self._last_stage = False
        self._closed = 0
        self._hand_hist = []
        self._anchor = None
        self._open = None
        self.last_decision = None

    def _features(self, obs) -> dict:
        """The network's inputs of one step (the pointer student adds its ``z``)."""
        return self.featurizer(obs)

    @torch.no_grad()
    def act(self, obs) -> np.ndarray:
        f = self.last_features = self._features(obs)
        if self.net.pointer_head is None:
            u, alpha = self.net(as_batch(f))
            self.last_alpha = alpha[0].numpy()
            return u[0].numpy().astype(np.float64)
        prev_state = self.pointer_state
        prev = torch.tensor([prev_state])
        batch = as_batch(f)
        out = self.net.pointer(batch, prev=prev)
        k = int(out["index"][0])
        last = self.last_pointer
        if last is not None and k != last and f["G_mask"][last] > 0.5 \
                and out["alpha"][0, k] < self.switch_ratio * out["alpha"][0, last]:
            # hysteresis: stay with the candidate the hand is going to unless another one is
            # clearly preferred (near-equal candidates swapped the argmax from step to step)
            out = self.net.pointer(batch, index=torch.tensor([last]), prev=prev)
        gate_open = float(out["gate"][0]) > 0.0
        decision = {"ptr_prev": np.asarray(prev_state, np.float32), "gate_index": np.int64(out["index"][0]),
                    "gate_free": np.float32(0.0), "gate_open": np.float32(gate_open),
                    "k_free": np.float32(0.0), "k": np.int64(-1),
                    "lift_anchor": np.zeros(9, np.float32), "lift_on": np.float32(0.0)}
        if self.explore is not None and f["G_mask"].any() and not self._closed:
            gate_open, sampled = self._sample_decisions(out, last is None)
            decision.update(gate_free=np.float32(1.0), gate_open=np.float32(gate_open))
            if sampled is not None:
                decision.update(k_free=np.float32(1.0), k=np.int64(sampled))
                out = self.net.pointer(batch, index=torch.tensor([sampled]), prev=prev)
        self.last_decision = decision
        alpha = self.last_alpha = out["alpha"][0].numpy()
        u = out["u"][0].numpy().astype(np.float64)
        pointer, grasp = None, False
        rule = self.stage_rule or self.net.config.stage_rule
        if rule not in STAGE_RULES:
            raise ValueError(f"unknown stage_rule {rule!r}; valid: {', '.join(STAGE_RULES)}")
        close_rule = self.close_rule or self.net.config.close_rule
        if close_rule not in CLOSE_RULES:
            raise ValueError(f"unknown close_rule {close_rule!r}; valid: {', '.join(CLOSE_RULES)}")
        self._hand_hist = (self._hand_hist + [np.asarray(f["e"][0:3], float)])[-4:]
        if gate_open and f["G_mask"].any():
            pointer = int(out["index"][0])  # argmax α, or the sampled one (never a padded candidate)
            grasp = float(out["stage"][0]) > 0.0
            if rule != "learned" and pointer == self.last_pointer:
                grasp = grasp or self._last_stage
                if rule == "arrive" and not grasp:
                    grasp = self._arrived(f, pointer, out["offset_pre"][0].numpy())
        if close_rule == "arrive":
            pointer, grasp = self._close(obs, f, out, pointer, grasp)
        if pointer is not None:
            offset = out["offset_grasp" if grasp else "offset_pre"][0].numpy()
            u[:6] = pointer_command(f["G"][pointer], offset, f["xi"], slow=grasp,
                                    grasp_speed=self.net.config.grasp_speed)
            u[6:9] = out["rest"][0].numpy()
        elif "free_p" in out:
            R = rotation_from_6d(out["free_r6"][0].numpy())
            u[:6] = target_command(out["free_p"][0].numpy(), R, f["xi"])
        if self._closed:
            u[6] = self.close_command
        elif close_rule == "arrive" and self.hold_open and pointer is not None:
            if not grasp or self._open is None:
                self._open = float(u[6])
            else:
                u[6] = max(float(u[6]), self._open)  # the rule closes the jaws, not the head
        if pointer is None and self.net.lift_head is not None \
                and (self._closed or getattr(obs, "gripper_holding", False)):
            u[:6] = self._lift(obs, f, batch, prev)
        elif pointer is not None:
            self._anchor = None
        if pointer != self.last_pointer:
            self.log.append(f"{obs.step}: " + ("free command" if pointer is None else f"candidate {pointer}"))
        self.last_pointer, self._last_stage = pointer, grasp
        return u

    def _sample_decisions(self, out: dict, fresh: bool) -> tuple:
        """``explore``: the gate drawn from Bernoulli(σ(gate / gate_temperature)) and, when it
        opens fresh (no candidate at the last step), the candidate from softmax(logits /
        pointer_temperature) over the valid ones (``learning.ppo.decision_log_prob`` gives
        the same draw's log-probability). Returns ``(gate open, sampled candidate or None)``."""
        rng = self.explore
        p_open = 1.0 / (1.0 + np.exp(-float(out["gate"][0]) / self.gate_temperature))
        gate_open = bool(rng.random() < p_open)
        if not (gate_open and fresh):
            return gate_open, None
        logits = out["logits"][0].double().numpy() / self.pointer_temperature
        valid = np.isfinite(logits)
        w = np.exp(logits[valid] - logits[valid].max())
        idx = np.flatnonzero(valid)
        return gate_open, int(idx[rng.choice(len(idx), p=w / w.sum())])

    def _lift(self, obs, f: dict, batch: dict, prev) -> np.ndarray:
        """The lift head's command (``TeacherConfig.lift_head``): toward its target in the
        frame of the anchor, the goal's world pose at the lift's first step."""
        T_ab = np.asarray(obs.arm_base_world, float)
        if self._anchor is None:
            goal = np.asarray(obs.ee_goal, float)
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = rpy_matrix(goal[3:6]), goal[:3]
            self._anchor = T_ab @ T
            self.log.append(f"{obs.step}: lift")
        a = anchor_row(np.linalg.inv(T_ab) @ self._anchor)
        if self.last_decision is not None:
            self.last_decision.update(lift_anchor=a, lift_on=np.float32(1.0))
        out = self.net.pointer(batch, prev=prev, anchor=torch.from_numpy(a).unsqueeze(0))
        return lift_command(a, out["lift_p"][0].numpy(), out["lift_r6"][0].numpy(), f["xi"])

    def _close(self, obs, f: dict, out: dict, pointer, grasp) -> tuple:
        """``close_rule="arrive"``: latch the jaws shut at the pointed grasp; hold the grasp
        for ``close_steps``, then shut the gate (the lift); reopen after closing on nothing.
        Returns the (pointer, grasp) to act on."""
        if not self._closed:
            if pointer is not None and grasp and pointer == self.last_pointer and self._last_stage \
                    and self._at_grasp(f, pointer, out["offset_grasp"][0].numpy()):
                self._closed = 1
                self.log.append(f"{obs.step}: at the grasp of candidate {pointer}: close")
            return pointer, grasp
        self._closed += 1
        holding = bool(getattr(obs, "gripper_holding", False))
        if self._closed > self.close_steps + 1 and not holding and abs(float(obs.gripper_q)) < 0.02:
            self._closed = 0
            self._anchor = None
            self.log.append(f"{obs.step}: closed on nothing: open")
            return pointer, grasp
        if self._closed <= self.close_steps + 1 and not holding and self.last_pointer is not None:
            return self.last_pointer, True          # hold the grasp while the jaws close
        return None, False                          # the lift: the direct head, jaws shut

    def _at_grasp(self, f: dict, k: int, offset: np.ndarray) -> bool:
        """The goal within 1 mm of candidate ``k``'s grasp (``offset`` in its frame) and the
        hand within ``close_tolerance`` of it, or within ``arrive_tolerance`` and stalled
        (moved < 2 mm over the last 3 steps)."""
        dp, angle, goal = self._hand_error(f, k, offset)
        if goal >= 1e-3:
            return False
        if dp < self.close_tolerance[0] and angle < self.close_tolerance[1]:
            return True
        hist = self._hand_hist
        stalled = len(hist) == 4 and max(float(np.linalg.norm(h - hist[-1])) for h in hist) < 0.002
        return stalled and dp < self.arrive_tolerance[0] and angle < self.arrive_tolerance[1]

    @staticmethod
    def _hand_error(f: dict, k: int, offset: np.ndarray) -> tuple:
        """(hand distance [m], hand rotation error [rad], goal distance [m]) to candidate
        ``k``'s pose shifted by ``offset`` in its frame."""
        R, p = candidate_frame(f["G"][k])
        target = p + R @ offset
        e, xi = np.asarray(f["e"], float), np.asarray(f["xi"], float)
        x, y = e[3:6], e[6:9]
        angle = rotation_angle(R, np.stack([x, y, np.cross(x, y)], axis=1))
        return (float(np.linalg.norm(e[0:3] - target)), angle, float(np.linalg.norm(xi[0:3] - target)))

    @property
    def engaged(self) -> bool:
        """The hand is going to a candidate (the gate open) or the jaws are latched shut."""
        return self.last_pointer is not None or bool(self._closed)

    @property
    def pointer_state(self) -> list:
        """``[gate open, grasp stage]`` (0/1) of the last ``act``: the ``prev`` input of the
        pointer head at the next step (DAgger records it: ``devigrasp.training``)."""
        return [float(self.last_pointer is not None), float(self._last_stage)]

    def _arrived(self, f: dict, k: int, offset: np.ndarray) -> bool:
        """The accumulated goal is within 1 mm of candidate ``k``'s pre-grasp (shifted by
        ``offset`` in its frame) and the measured hand within ``arrive_tolerance`` of it."""
        dp, angle, goal = self._hand_error(f, k, offset)
        return goal < 1e-3 and dp < self.arrive_tolerance[0] and angle < self.arrive_tolerance[1]


class StudentPolicy:
    """The visual student: ``perception`` THM/recovery features, GRU state across steps
    (zeroed by ``reset``, i.e. at every episode boundary)."""

    def __init__(self, net, doc: dict | None = None, max_steps: int = 150):
        self.net = net.eval()
        self.doc = doc or {}
        self.name = student_name(net.config)
        self.featurizer = StudentFeaturizer(window=net.config.window, max_steps=max_steps)
        self.h = None
        self.log: list[str] = []

    def reset(self, obs=None, grasps=None, object_size=None, com=None) -> None:
        self.featurizer.reset()
        self.h = None
        self.log = []

    @torch.no_grad()
    def act(self, obs) -> np.ndarray:
        feats = self.featurizer(obs)
        u, self.h = self.net.step(as_batch(feats), self.h)
        return u[0].numpy().astype(np.float64)


class PointerStudentPolicy(TeacherPolicy):
    """The pointer student (``learning.student``, ``StudentConfig.pointer``): the student's
    visual memory (THM/recovery features, CNN, TMA, GRU) and the teacher's pointer machinery
    (``TeacherPolicy``'s candidate, stage, close and lift rules) over the candidates at an
    *estimated* object pose. ``act(obs)`` expects ``obs`` with the estimate in place of the
    object's pose and the table's height (``devigrasp.policies.estimated.EstimatedPosePolicy``
    puts it there: ``needs_estimate`` names the estimator, ``StudentConfig.estimator``);
    ``observe(obs)`` advances the
    visual memory alone, on the steps before a first estimate (the estimator's own command
    drives them). The views are read from ``obs`` as they are (the estimate touches none)."""

    def __init__(self, student, doc: dict | None = None, max_steps: int = 150):
        super().__init__(student.pointer_net, doc)
        self.student = student.eval()
        self.needs_estimate = student.config.estimator
        self.free_arm = student.config.free_arm
        self.name = student_name(student.config)
        self.student_featurizer = StudentFeaturizer(window=student.config.window, max_steps=max_steps)
        self.h = None
        self.last_student_features = None

    def reset(self, obs, grasps, object_size, com=None) -> None:
        super().reset(obs, grasps, object_size, com=com)
        self.student_featurizer.reset()
        self.h = None
        self.last_student_features = None

    @torch.no_grad()
    def observe(self, obs) -> np.ndarray:
        """One step of the visual memory; returns ``z`` (the GRU's output)."""
        sf = self.last_student_features = self.student_featurizer(obs)
        z, self.h = self.student.recurrent_step(as_batch(sf, keys=STUDENT_INPUTS), self.h)
        self.last_features = None
        return z[0].numpy()

    def _features(self, obs) -> dict:
        z = self.observe(obs)
        f = self.featurizer(obs)
        f["z"] = z
        return f


def student_name(config) -> str:
    """The bench name of a student of this ``StudentConfig``: ``student-<variant>``, or
    ``student-ga-<variant>`` with the pointer head."""
    return f"student-{'ga-' if config.pointer is not None else ''}{config.variant}"


STUDENT_INPUTS = ("img", "held", "tokens", "token_valid", "token_tau", "s", "xi")


def load_network(checkpoint, kind: str | None = None):
    """``(network, json doc)`` of a checkpoint, cached per file and mtime."""
    pt, _ = ckpt.paths(checkpoint)
    key = (str(pt.resolve()), pt.stat().st_mtime_ns if pt.exists() else 0, kind)
    if key not in _CACHE:
        _CACHE[key] = ckpt.load(pt, kind)
    return _CACHE[key]


def load_policy(name: str, checkpoint):
    """A policy for ``devigrasp bench`` from its name and checkpoint (module docstring)."""
    if checkpoint is None:
        raise ValueError(f"policy {name!r} needs a checkpoint (--checkpoint PATH)")
    if torch.get_num_threads() != 1:
        torch.set_num_threads(1)
    if name == "teacher":
        net, doc = load_network(checkpoint, "teacher")
        return TeacherPolicy(net, doc)
    if name == "student" or name.startswith("student-"):
        net, doc = load_network(checkpoint, "student")
        held = student_name(net.config)
        if name != "student" and name != held:
            raise ValueError(f"policy {name!r} but {Path(checkpoint).name} holds a {held}: "
                             f"use --policy {held} (or student)")
        if net.pointer_net is not None:
            return PointerStudentPolicy(net, doc)
        return StudentPolicy(net, doc)
    raise ValueError(f"unknown learned policy {name!r}; valid: teacher, student, student-<variant>, "
                     f"student-ga-<variant> with variant in cnn, thm, tma")
