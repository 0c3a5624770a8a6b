"""DAgger: an aggregated dataset of labelled episodes, the mixture schedule and the BC losses.

Iteration ``i`` rolls out the mixture policy — the expert's action with probability
``β_i = β_0·decay^i`` per step, else the learner's — labels *every* visited state with the
expert (the teacher, or the classical ``oracle`` run alongside), adds the episodes to the
aggregate and retrains on all of it with ``L_BC = E‖u − u*‖²`` (paper, "Training"). ``β_0 = 1``
makes iteration 0 plain behaviour cloning. The rollouts need the simulator and live in
``devigrasp.training``; this module only holds data and losses.

An episode is a dict of arrays with a leading time axis ``T`` and a ``label`` (T, 9).
"""

from __future__ import annotations

import numpy as np
import torch


def beta_schedule(iteration: int, beta0: float = 1.0, decay: float = 0.5) -> float:
    """Probability of executing the expert's action in DAgger iteration ``iteration``."""
    if iteration < 0:
        raise ValueError("iteration must be >= 0")
    return float(beta0 * decay ** iteration)


def mix(learner: np.ndarray, expert: np.ndarray, beta: float, rng: np.random.Generator) -> np.ndarray:
    """The action to execute: the expert's with probability ``beta``."""
    return np.asarray(expert if rng.random() < beta else learner, np.float32)


class Aggregate:
    """DAgger's growing dataset of labelled episodes (optionally capped, oldest dropped)."""

    def __init__(self, max_steps: int | None = None):
        self.episodes: list[dict] = []
        self.max_steps = max_steps

    def add(self, episode: dict) -> None:
        T = len(episode["label"])
        if T == 0:
            return
        for k, v in episode.items():
            if len(v) != T:
                raise ValueError(f"episode field {k!r} has {len(v)} steps, the labels {T}")
        self.episodes.append(episode)
        while self.max_steps is not None and self.n_steps > self.max_steps and len(self.episodes) > 1:
            self.episodes.pop(0)

    def extend(self, episodes) -> None:
        for e in episodes:
            self.add(e)

    @property
    def n_steps(self) -> int:
        return sum(len(e["label"]) for e in self.episodes)

    def __len__(self) -> int:
        return len(self.episodes)

    def flat(self, keys) -> dict:
        """Every step of every episode, concatenated: ``{key: (N, ...)}``."""
        return {k: np.concatenate([e[k] for e in self.episodes]) for k in keys}

    def nbytes(self) -> int:
        return sum(v.nbytes for e in self.episodes for v in e.values())


def held_images(img: np.ndarray, held_age: np.ndarray) -> np.ndarray:
    """THM images of an episode from its current images: ``held[t, v] = img[t − age, v]`` for
    ``age = held_age[t, v] >= 0``, else zeros (what ``StudentFeaturizer`` returns online)."""
    T, V = held_age.shape
    out = np.zeros_like(img)
    for v in range(V):
        ok = held_age[:, v] >= 0
        src = np.arange(T)[ok] - held_age[ok, v]
        out[ok, v] = img[src, v]
    return out


def pad_episodes(episodes, keys, device="cpu") -> tuple[dict, torch.Tensor]:
    """Batch of episodes padded to the longest: ``({key: (B, T, ...)}, valid (B, T))``. A
    ``held`` key is rebuilt from ``img`` and ``held_age``."""
    T = max(len(e["label"]) for e in episodes)
    out = {}
    for k in keys:
        arrs = []
        for e in episodes:
            a = held_images(e["img"], e["held_age"]) if (k == "held" and "held" not in e) else e[k]
            pad = np.zeros((T - len(a),) + a.shape[1:], a.dtype)
            arrs.append(np.concatenate([a, pad]))
        x = torch.from_numpy(np.stack(arrs))
        out[k] = x.float() if x.dtype in (torch.float64,) else x
        out[k] = out[k].to(device)
    valid = torch.zeros(len(episodes), T, dtype=torch.bool)
    for i, e in enumerate(episodes):
        valid[i, :len(e["label"])] = True
    return out, valid.to(device)


def masked_mse(pred: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Mean over valid steps of ‖pred − target‖² (sum over the 9 action entries)."""
    err = ((pred - target) ** 2).sum(-1)
    return (err * valid).sum() / valid.sum().clamp(min=1)


def _step(net, opt, loss: torch.Tensor, losses: list, on_batch, n: int) -> None:
    """One gradient step of a BC loop (gradient norm clipped at 1); records the loss and
    reports it with the batch's sample count ``n``."""
    opt.zero_grad()
    loss.backward()
    torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
    opt.step()
    losses.append(loss.item())
    if on_batch is not None:
        on_batch(losses[-1], n)


STUDENT_KEYS = ("tokens", "token_valid", "token_tau", "s", "xi", "label")


def train_student(net, data: Aggregate, opt, *, epochs: int = 1, batch_episodes: int = 8,
                  rng: np.random.Generator, device="cpu", on_batch=None) -> list[float]:
    """Sequence BC on whole episodes (the GRU starts from zero at each episode's first step)."""
    keys = STUDENT_KEYS + (net.image_key,)
    losses = []
    for _ in range(epochs):
        order = rng.permutation(len(data.episodes))
        for i in range(0, len(order), batch_episodes):
            eps = [data.episodes[j] for j in order[i:i + batch_episodes]]
            batch, valid = pad_episodes(eps, keys, device)
            u, _ = net(batch)
            _step(net, opt, masked_mse(u, batch["label"], valid), losses, on_batch, int(valid.sum()))
    return losses


TEACHER_KEYS = ("f_o", "s", "e", "xi", "G", "G_mask")


POINTER_KEYS = ("ptr_index", "ptr_offset", "ptr_stage", "ptr_free")
"""Per-step pointer labels (``head="pointer"``): the expert's candidate index (−1: the hand
was not driven to a candidate); the target's offset in that candidate's frame (3) [m]; its
stage (0: the pre-grasp, 1: the grasp pose, approached slowly and closed on); the pose the
expert moved the hand's goal toward, in the arm-base frame (9: position [m], first two
rotation columns; the goal itself where it held still)."""

POINTER_PAIR_KEYS = ("ptr_pair", "ptr_pair_valid")
"""Optional pointer labels (episodes recorded since they were added): both stages' offsets
(pre-grasp, grasp: 6) [m] of the expert's plan at every step with a candidate, and which of the
two are valid (2). With them both offsets are trained at every such step, not only the labelled
stage's: a policy that switches stage by its own rule (``TeacherPolicy.stage_rule``) a step
before the expert does reads a grasp offset it was trained on."""


def _pose_mse(p: torch.Tensor, r6: torch.Tensor, target: torch.Tensor, offset_scale: float) -> tuple:
    """``(position, rotation)`` MSE of predicted poses (position (N, 3), two rotation columns
    (N, 6)) on ``target`` (N, 9): the position in ``offset_scale`` units, 10 × the columns'."""
    position = (((p - target[:, 0:3]) / offset_scale) ** 2).sum(-1).mean()
    rotation = 10.0 * ((r6 - target[:, 3:9]) ** 2).sum(-1).mean()
    return position, rotation


LIFT_KEYS = ("lift_anchor", "lift_target", "lift_valid")
"""Per-step lift labels (a teacher with ``lift_head``): the anchor the lift head reads (9, the
expert's grasp pose in the arm-base frame, ``learning.features.anchor_row``), the waypoint the
expert moved the hand toward in the anchor's frame (9, ``learning.features.lift_label``), and
whether the step was in the expert's lift (1) or not (0: both zeros)."""


def lift_loss(out: dict, batch: dict, offset_scale: float = 0.01) -> tuple[torch.Tensor, dict]:
    """MSE of a lift head's target on the expert's lift waypoints, over the steps of the
    expert's lift (``lift_valid``): position in ``offset_scale`` units, 10 × the rotation
    columns' (as the free-target head's). Zero when the batch holds no lift step."""
    valid = batch["lift_valid"] > 0.5
    if not valid.any():
        return out["lift_p"].sum() * 0.0, {}
    lp, lr = _pose_mse(out["lift_p"][valid], out["lift_r6"][valid], batch["lift_target"][valid], offset_scale)
    return lp + lr, {"lift_position": lp.item(), "lift_rotation": lr.item()}


def pointer_loss(out: dict, batch: dict, offset_scale: float = 0.01) -> tuple[torch.Tensor, dict]:
    """Loss of a pointer head's output ``out`` (``TeacherNet.pointer``) on the expert's labels:
    cross-entropy of the attention logits on the expert's candidate, BCE of the stage, MSE in
    units of ``offset_scale`` [m] (1 cm → 1) of the labelled stage's offset (of both stages'
    valid offsets, summed over the stage pair and averaged over the valid ones, when the batch
    holds ``POINTER_PAIR_KEYS``) and MSE of the
    gripper and base commands (``label[:, 6:9]``), each over the steps with a candidate; BCE
    of the gate over all steps; with a free-target head, MSE of its pose on the expert's
    (position in ``offset_scale`` units, 10 × the rotation columns') over all steps.
    Returns ``(loss, parts)``."""
    idx = batch["ptr_index"].long()
    on = idx >= 0
    gate = torch.nn.functional.binary_cross_entropy_with_logits(out["gate"], on.float())
    parts = {"gate": gate.item()}
    loss = gate
    if on.any():
        ce = torch.nn.functional.cross_entropy(out["logits"][on], idx[on])
        stage = batch["ptr_stage"][on]
        if "ptr_pair" in batch:
            both = torch.cat([out["offset_pre"][on], out["offset_grasp"][on]], dim=-1)
            err = (((both - batch["ptr_pair"][on]) / offset_scale) ** 2).reshape(-1, 2, 3).sum(-1)
            valid = batch["ptr_pair_valid"][on]
            off = (err * valid).sum() / valid.sum().clamp(min=1.0)
        else:
            offsets = torch.where(stage[:, None] > 0.5, out["offset_grasp"][on], out["offset_pre"][on])
            off = (((offsets - batch["ptr_offset"][on]) / offset_scale) ** 2).sum(-1).mean()
        st = torch.nn.functional.binary_cross_entropy_with_logits(out["stage"][on], stage)
        rest = ((out["rest"][on] - batch["label"][on, 6:9]) ** 2).sum(-1).mean()
        loss = loss + ce + off + st + rest
        parts.update(pointer_ce=ce.item(), offset=off.item(), stage=st.item(), rest=rest.item())
    if "free_p" in out:
        free = batch["ptr_free"]
        fp, fr = _pose_mse(out["free_p"], out["free_r6"], free, offset_scale)
        loss = loss + fp + fr
        parts.update(free_position=fp.item(), free_rotation=fr.item())
    if "lift_p" in out:
        lift, lift_parts = lift_loss(out, batch, offset_scale)
        loss = loss + lift
        parts.update(lift_parts)
    return loss, parts


def previous_pointer(episode: dict) -> np.ndarray:
    """(T, 2) the ``prev`` input of ``TeacherNet.pointer`` at each step of an episode: its
    recorded ``ptr_prev`` (the learner's own previous gate and stage in a DAgger rollout,
    ``devigrasp.training``), else the previous step's (gate open, grasp stage) of its pointer
    labels (zeros at its first step)."""
    if "ptr_prev" in episode:
        return np.asarray(episode["ptr_prev"], np.float32).reshape(-1, 2)
    on = (np.asarray(episode["ptr_index"]) >= 0).astype(np.float32)
    stage = np.asarray(episode["ptr_stage"], np.float32) * on
    prev = np.zeros((len(on), 2), np.float32)
    prev[1:, 0], prev[1:, 1] = on[:-1], stage[:-1]
    return prev


def train_teacher_bc(net, data: Aggregate, opt, *, epochs: int = 1, batch_size: int = 256,
                     rng: np.random.Generator, device="cpu", on_batch=None) -> list[float]:
    """Per-step BC of the teacher's mean action on the aggregate's labels,
    ``E‖u − u*‖²``; a pointer head (``net.pointer_head``) adds ``pointer_loss`` on the
    ``POINTER_KEYS`` labels."""
    pointer = getattr(net, "pointer_head", None) is not None
    keys = TEACHER_KEYS + ("label",) + (POINTER_KEYS if pointer else ())
    missing = [k for k in keys if data.episodes and k not in data.episodes[0]]
    if pointer and data.episodes and all(k in e for e in data.episodes for k in POINTER_PAIR_KEYS):
        keys = keys + POINTER_PAIR_KEYS
    lift = pointer and getattr(net, "lift_head", None) is not None
    if lift:
        keys = keys + LIFT_KEYS
        missing += [k for k in LIFT_KEYS if data.episodes and k not in data.episodes[0]]
    if missing:
        raise ValueError(f"the episodes lack {missing}: a pointer head needs episodes labelled by "
                         f"the classical expert with its candidate (devigrasp.training)"
                         + (", a lift head its lift waypoints" if lift else ""))
    flat = data.flat(keys)
    if pointer:
        flat["ptr_prev"] = np.concatenate([previous_pointer(e) for e in data.episodes])
        keys = keys + ("ptr_prev",)
    flat = {k: torch.from_numpy(np.asarray(v, np.float32)).to(device) for k, v in flat.items()}
    n = len(flat["label"])
    losses = []
    for _ in range(epochs):
        order = torch.from_numpy(rng.permutation(n))
        for i in range(0, n, batch_size):
            idx = order[i:i + batch_size]
            batch = {k: flat[k][idx] for k in keys}
            obs = {k: batch[k] for k in TEACHER_KEYS}
            if pointer:
                # the offsets of the expert's candidate, after the previous gate and stage
                out = net.pointer(obs, index=batch["ptr_index"], prev=batch["ptr_prev"],
                                  anchor=batch["lift_anchor"] if lift else None)
                u = out["u"]
            else:
                u, _ = net(obs)
            loss = ((u - batch["label"]) ** 2).sum(-1).mean()
            if pointer:
                loss = loss + pointer_loss(out, batch)[0]
            _step(net, opt, loss, losses, on_batch, len(idx))
    return losses


POINTER_STUDENT_KEYS = ("f_o", "e", "txi", "G", "G_mask", "est_on")
"""Per-step inputs of a pointer student's pointer part (``learning.student``,
``StudentConfig.pointer``), beside its visual inputs (``STUDENT_KEYS``): the teacher's features
at the *estimated* object pose (``txi``: the teacher's ξ there) and whether the step had an
estimate (``est_on``; before a first one nothing is trained on the step)."""


def train_pointer_student(net, data: Aggregate, opt, *, epochs: int = 1, batch_episodes: int = 8,
                          rng: np.random.Generator, device="cpu", on_batch=None) -> list[float]:
    """Sequence BC of a pointer student on whole episodes: the GRU runs over each episode from
    a zero state, and at the steps with an estimate its outputs ``z`` feed the pointer part,
    trained as a pointer teacher is (``train_teacher_bc``: MSE of the direct head's command on
    the expert's, ``pointer_loss`` with both stages' offsets and the lift head's loss), after
    the recorded ``prev`` (``previous_pointer``). The gradient reaches the visual memory
    through ``z``."""
    keys = STUDENT_KEYS + (net.image_key,) + POINTER_STUDENT_KEYS + POINTER_KEYS + POINTER_PAIR_KEYS + ("ptr_prev",)
    lift = net.pointer_net.lift_head is not None
    if lift:
        keys = keys + LIFT_KEYS
    need = [k for k in keys if k not in ("held", "ptr_prev")]
    missing = sorted({k for e in data.episodes for k in need if k not in e})
    if missing:
        raise ValueError(f"the episodes lack {missing}: a pointer student needs episodes recorded for it "
                         f"(devigrasp.training, a student config with 'pointer')")
    pointer_keys = TEACHER_KEYS + ("label",) + POINTER_KEYS + POINTER_PAIR_KEYS + (LIFT_KEYS if lift else ())
    losses = []
    for _ in range(epochs):
        order = rng.permutation(len(data.episodes))
        for i in range(0, len(order), batch_episodes):
            eps = [{**data.episodes[j], "ptr_prev": previous_pointer(data.episodes[j])}
                   for j in order[i:i + batch_episodes]]
            batch, valid = pad_episodes(eps, keys, device)
            z, _ = net.recurrent(batch)
            on = valid & (batch["est_on"] > 0.5)
            if not on.any():
                continue
            flat = {k: batch["txi" if k == "xi" else k][on] for k in pointer_keys}
            flat = {k: (v if k == "ptr_index" else v.float()) for k, v in flat.items()}
            obs = {k: flat[k] for k in TEACHER_KEYS}
            obs["z"] = z[on]
            out = net.pointer_net.pointer(obs, index=flat["ptr_index"], prev=batch["ptr_prev"][on].float(),
                                          anchor=flat["lift_anchor"] if lift else None)
            loss = ((out["u"] - flat["label"]) ** 2).sum(-1).mean() + pointer_loss(out, flat)[0]
            _step(net, opt, loss, losses, on_batch, int(on.sum()))
    return losses
