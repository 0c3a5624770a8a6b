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
import torch.nn.functional as F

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
        n = batch["advantages"].shape[0]
        adv = batch["advantages"]
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        stats: dict[str, float] = {}
        count = 0
        critic_only = self.updates < cfg.critic_warmup
        for _ in range(cfg.epochs):
            perm = torch.randperm(n, generator=self.generator)
            for idx in perm.chunk(cfg.minibatches):
                obs = {k: v[idx] for k, v in batch["obs"].items()}
                logp, entropy, extra = self.policy_terms(obs, batch, idx)
                values = self.net.value(obs)
                terms = ppo_loss(logp, batch["logp"][idx], adv[idx], values, batch["values"][idx],
                                 batch["returns"][idx], entropy, clip=cfg.clip,
                                 value_clip=cfg.value_clip, value_coef=cfg.value_coef,
                                 entropy_coef=cfg.entropy_coef)
                loss = cfg.value_coef * terms["value"] if critic_only else terms["loss"]
                if not critic_only:
                    for term in extra.values():
                        loss = loss + term[0] * term[1]
                terms.update({k: v[1] for k, v in extra.items()})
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
        out["std"] = self.spread()
        return out

    def policy_terms(self, obs: dict, batch: dict, idx) -> tuple:
        """``(log π(a), entropy, {name: (weight, loss)})`` of one minibatch: the diagonal
        Gaussian around the network's command, and the BC term toward the expert's labels."""
        dist = self.net.distribution(obs)
        logp = dist.log_prob(batch["actions"][idx]).sum(-1)
        extra = {}
        if self.bc_coef > 0 and "labels" in batch:
            extra["bc"] = (self.bc_coef, ((dist.mean - batch["labels"][idx]) ** 2).sum(-1).mean())
        return logp, dist.entropy().sum(-1), extra

    def spread(self) -> float:
        """The exploration's scale for the log (the Gaussian's mean std)."""
        return float(self.net.log_std.detach().exp().mean())


DECISION_KEYS = ("ptr_prev", "gate_index", "gate_free", "gate_open", "k_free", "k", "lift_anchor", "lift_on")
"""What a pointer head's PPO rollout records per step beside the teacher's features
(``learning.policies.TeacherPolicy.last_decision``)."""


def decision_log_prob(net, obs: dict, gate_temperature: float = 2.0, pointer_temperature: float = 0.5):
    """Log-probability and entropy (B,) of a pointer head's sampled decisions
    (``TeacherPolicy._sample_decisions``), and the pointer output the gate was read from::

        log π = gate_free · log Bernoulli(gate_open; σ(gate / T_g))
              + k_free · log softmax(logits / T_p)[k]

    ``gate`` is read on candidate ``gate_index`` with the step's ``ptr_prev`` memory, as the
    rollout read it; a step with neither decision free has log π = 0."""
    out = net.pointer(obs, index=obs["gate_index"], prev=obs["ptr_prev"])
    g = out["gate"] / gate_temperature
    opened, gate_free = obs["gate_open"], obs["gate_free"]
    logp = gate_free * (opened * F.logsigmoid(g) + (1 - opened) * F.logsigmoid(-g))
    p = torch.sigmoid(g)
    entropy = gate_free * -(p * F.logsigmoid(g) + (1 - p) * F.logsigmoid(-g))
    logits = out["logits"] / pointer_temperature
    free = obs["k_free"] > 0.5
    if free.any():
        logq = torch.log_softmax(logits[free], dim=-1)
        k = obs["k"][free].long()
        lp = logq.gather(1, k[:, None]).squeeze(1)
        q = logq.exp()
        ent = -(q * torch.nan_to_num(logq, neginf=0.0)).sum(-1)
        rows = (free.nonzero().squeeze(1),)
        logp = logp.index_put(rows, logp[free] + lp)
        entropy = entropy.index_put(rows, entropy[free] + ent)
    return logp, entropy, out


def anchor_loss(net, ref, obs: dict, offset_scale: float = 0.01) -> torch.Tensor:
    """How far a pointer head's deterministic outputs moved from the reference network's
    (``ref``, the fine-tuning's start) on the rollout's states, at the candidate the hand was
    sent to: MSE of the direct command, of both offsets and of the lift target (in units of
    ``offset_scale`` [m], the lift's rotation columns ×10, as ``learning.dagger``'s losses),
    of the gripper and base commands, and the KL of the stage's Bernoulli from the reference's.
    Decision PPO moves the gate and the attention; this keeps the rest where behaviour cloning
    put it."""
    index = torch.where(obs["k_free"] > 0.5, obs["k"], obs["gate_index"])
    anchor = obs["lift_anchor"]
    cur = net.pointer(obs, index=index, prev=obs["ptr_prev"], anchor=anchor)
    with torch.no_grad():
        tgt = ref.pointer(obs, index=index, prev=obs["ptr_prev"], anchor=anchor)
    loss = ((cur["u"] - tgt["u"]) ** 2).sum(-1).mean() + ((cur["rest"] - tgt["rest"]) ** 2).sum(-1).mean()
    for key in ("offset_pre", "offset_grasp"):
        loss = loss + (((cur[key] - tgt[key]) / offset_scale) ** 2).sum(-1).mean()
    p_ref = torch.sigmoid(tgt["stage"])                # the stage's KL(ref || current): 0 at the start
    loss = loss + (F.binary_cross_entropy_with_logits(cur["stage"], p_ref)
                   - F.binary_cross_entropy_with_logits(tgt["stage"], p_ref))
    if "lift_p" in cur:
        on = obs["lift_on"]
        lift = (((cur["lift_p"] - tgt["lift_p"]) / offset_scale) ** 2).sum(-1) \
            + 100.0 * ((cur["lift_r6"] - tgt["lift_r6"]) ** 2).sum(-1)
        loss = loss + (on * lift).sum() / on.sum().clamp(min=1.0)
    return loss


class DecisionPPO(PPO):
    """PPO on a pointer head's two decisions (the gate, the candidate it opens on; the rest of
    its command is deterministic, ``learning.teacher``): the ratio is
    ``decision_log_prob``'s, and ``anchor_coef · anchor_loss`` toward ``ref`` replaces the BC
    term. ``batch["obs"]`` holds the teacher's features and ``DECISION_KEYS``."""

    def __init__(self, net, ref, config: PPOConfig | None = None, generator: torch.Generator | None = None):
        super().__init__(net, config, generator)
        if net.pointer_head is None:
            raise ValueError("DecisionPPO needs a pointer-head teacher (config head='pointer')")
        self.ref = ref.eval()
        for p in self.ref.parameters():
            p.requires_grad_(False)
        self._entropy = 0.0

    def policy_terms(self, obs: dict, batch: dict, idx) -> tuple:
        cfg = self.cfg
        logp, entropy, _ = decision_log_prob(self.net, obs, cfg.gate_temperature, cfg.pointer_temperature)
        free = obs["gate_free"].sum().clamp(min=1.0)
        self._entropy = float(entropy.detach().sum() / free)
        return logp, entropy, {"anchor": (cfg.anchor_coef, anchor_loss(self.net, self.ref, obs))}

    def spread(self) -> float:
        """The decisions' mean entropy per free step of the last minibatch [nats]."""
        return self._entropy
