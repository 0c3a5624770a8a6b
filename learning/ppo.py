"""A thin PPO (clipped surrogate, clipped value loss, GAE) for the teacher.

Own code rather than ``rsl-rl-lib``: rsl_rl's runner wants a batched ``VecEnv`` of flat torch
observations stepped in lock-step on one device, and an MLP ``ActorCritic``; here the env is a
25–40 ms PyBullet step in worker processes that roll out whole chunks themselves, the teacher
takes a dict with a candidate set, and the fine-tuning adds a behaviour-cloning term toward the
classical expert's labels. The loss is rsl_rl's (same clipping, same value clipping, the same
time-out bootstrap), so results stay comparable, and it is ~100 lines a test can check by hand.

Conventions: arrays are time-major ``(T, E)``; ``dones[t] = 1`` when the episode ended after the
action of step ``t``; ``timeouts[t] = 1`` when that end was a truncation (time limit), whose
return is bootstrapped with ``γ·V`` of the last observation (``timeout_values``).
"""

from __future__ import annotations

import numpy as np
import torch

from .ppo_config import PPOConfig  # noqa: F401  (re-exported: learning.ppo.PPOConfig)


def gae(rewards, values, dones, last_values, gamma: float = 0.99, lam: float = 0.95,
        timeouts=None, timeout_values=None):
    """Generalized advantage estimation. Returns ``(advantages, returns)`` (T, E) float32.

    δ_t = r_t + γ V_{t+1} (1 − d_t) − V_t,  A_t = δ_t + γ λ (1 − d_t) A_{t+1},  R_t = A_t + V_t.
    """
    r = np.asarray(rewards, np.float64).copy()
    v = np.asarray(values, np.float64)
    d = np.asarray(dones, np.float64)
    if r.ndim == 1:
        r, v, d = r[:, None], v[:, None], d[:, None]
        last_values = np.atleast_1d(last_values)
        if timeouts is not None:
            timeouts, timeout_values = np.asarray(timeouts)[:, None], np.asarray(timeout_values)[:, None]
        squeeze = True
    else:
        squeeze = False
    if timeouts is not None:
        r += gamma * np.asarray(timeout_values, np.float64) * np.asarray(timeouts, np.float64)
    T = r.shape[0]
    adv = np.zeros_like(r)
    last = np.zeros(r.shape[1])
    for t in reversed(range(T)):
        v_next = np.asarray(last_values, np.float64) if t == T - 1 else v[t + 1]
        nonterminal = 1.0 - d[t]
        delta = r[t] + gamma * v_next * nonterminal - v[t]
        last = delta + gamma * lam * nonterminal * last
        adv[t] = last
    ret = adv + v
    if squeeze:
        adv, ret = adv[:, 0], ret[:, 0]
    return adv.astype(np.float32), ret.astype(np.float32)


def ppo_loss(logp, old_logp, advantages, values, old_values, returns, entropy=None, *,
             clip: float = 0.2, value_clip: float | None = 0.2, value_coef: float = 1.0,
             entropy_coef: float = 0.0) -> dict:
    """rsl_rl's PPO loss terms (tensors of one minibatch); ``loss`` is what to minimise."""
    ratio = torch.exp(logp - old_logp)
    surrogate = -torch.min(ratio * advantages, torch.clamp(ratio, 1 - clip, 1 + clip) * advantages).mean()
    if value_clip is not None:
        clipped = old_values + (values - old_values).clamp(-value_clip, value_clip)
        value_loss = torch.max((values - returns) ** 2, (clipped - returns) ** 2).mean()
    else:
        value_loss = ((values - returns) ** 2).mean()
    ent = entropy.mean() if entropy is not None else torch.zeros(())
    loss = surrogate + value_coef * value_loss - entropy_coef * ent
    kl = ((ratio - 1) - (logp - old_logp)).mean()  # k3 estimator of KL(old || new)
    return {"loss": loss, "surrogate": surrogate, "value": value_loss, "entropy": ent, "approx_kl": kl,
            "clip_fraction": ((ratio - 1).abs() > clip).float().mean()}


class PPO:
    """``update(batch)`` on one rollout: ``batch`` holds the flat (T·E) ``obs`` dict of tensors,
    ``actions``, ``logp``, ``values``, ``advantages``, ``returns`` and optionally ``labels``."""

    def __init__(self, net, config: PPOConfig | None = None, generator: torch.Generator | None = None):
        self.net, self.cfg = net, config or PPOConfig()
        self.opt = torch.optim.Adam(net.parameters(), lr=self.cfg.learning_rate)
        self.generator = generator
        self.updates = 0
        self.bc_coef = self.cfg.bc_coef

    def update(self, batch: dict) -> dict:
        cfg = self.cfg
        n = batch["actions"].shape[0]
        adv = batch["advantages"]
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        stats: dict[str, float] = {}
        count = 0
        critic_only = self.updates < cfg.critic_warmup
        for _ in range(cfg.epochs):
            perm = torch.randperm(n, generator=self.generator)
            for idx in perm.chunk(cfg.minibatches):
                obs = {k: v[idx] for k, v in batch["obs"].items()}
                dist = self.net.distribution(obs)
                logp = dist.log_prob(batch["actions"][idx]).sum(-1)
                values = self.net.value(obs)
                terms = ppo_loss(logp, batch["logp"][idx], adv[idx], values, batch["values"][idx],
                                 batch["returns"][idx], dist.entropy().sum(-1), clip=cfg.clip,
                                 value_clip=cfg.value_clip, value_coef=cfg.value_coef,
                                 entropy_coef=cfg.entropy_coef)
                loss = cfg.value_coef * terms["value"] if critic_only else terms["loss"]
                if not critic_only and self.bc_coef > 0 and "labels" in batch:
                    bc = ((dist.mean - batch["labels"][idx]) ** 2).sum(-1).mean()
                    loss = loss + self.bc_coef * bc
                    terms["bc"] = bc
                self.opt.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(self.net.parameters(), cfg.max_grad_norm)
                self.opt.step()
                for k, v in terms.items():
                    if k != "loss":
                        stats[k] = stats.get(k, 0.0) + float(v.detach())
                count += 1
        self.updates += 1
        if not critic_only:
            self.bc_coef *= cfg.bc_decay
        out = {k: v / max(count, 1) for k, v in stats.items()}
        out["bc_coef"] = self.bc_coef
        out["std"] = float(self.net.log_std.detach().exp().mean())
        return out
