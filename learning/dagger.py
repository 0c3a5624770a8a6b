"""DAgger: an aggregated dataset of labelled episodes, the mixture schedule and the BC losses.

Iteration ``i`` rolls out the mixture policy — the expert's action with probability
``β_i = β_0·decay^i`` per step, else the learner's — labels *every* visited state with the
expert (the teacher, or the classical ``oracle`` run alongside), adds the episodes to the
aggregate and retrains on all of it with ``L_BC = E‖u − u*‖²`` (paper, "Training"). ``β_0 = 1``
makes iteration 0 plain behaviour cloning. The rollouts need the simulator and live in
``devigrasp.train``; this module only holds data and losses.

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
            loss = masked_mse(u, batch["label"], valid)
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
            opt.step()
            losses.append(loss.item())
            if on_batch is not None:
                on_batch(losses[-1], int(valid.sum()))
    return losses


TEACHER_KEYS = ("f_o", "s", "e", "xi", "G", "G_mask")


def train_teacher_bc(net, data: Aggregate, opt, *, epochs: int = 1, batch_size: int = 256,
                     rng: np.random.Generator, device="cpu", on_batch=None) -> list[float]:
    """Per-step BC of the teacher's mean action on the aggregate's labels."""
    flat = data.flat(TEACHER_KEYS + ("label",))
    flat = {k: torch.from_numpy(np.asarray(v, np.float32)).to(device) for k, v in flat.items()}
    n = len(flat["label"])
    losses = []
    for _ in range(epochs):
        order = torch.from_numpy(rng.permutation(n))
        for i in range(0, n, batch_size):
            idx = order[i:i + batch_size]
            u, _ = net({k: flat[k][idx] for k in TEACHER_KEYS})
            loss = ((u - flat["label"][idx]) ** 2).sum(-1).mean()
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
            opt.step()
            losses.append(loss.item())
            if on_batch is not None:
                on_batch(losses[-1], len(idx))
    return losses
