"""The grasp-aware privileged teacher (paper, "Grasp-Aware Privileged Teacher").

::

    q   = W_q [φ_o(f_o), s, e, ξ]                 k_i = W_k g_i      v_i = W_v g_i
    α_i = softmax_i(q·k_i / √d)   (invalid candidates masked: α_i = 0)
    z_g = W_o Σ_i α_i v_i
    u   = π_T([φ_o(f_o), s, e, ξ, z_g])           (9-D normalized command, tanh-bounded)

``pooling="mean"`` is the ablation without grasp attention: α uniform over the valid
candidates (the same projections and head, no state conditioning). A separate critic MLP on
the same inputs serves PPO; the action distribution is a diagonal Gaussian around ``u`` with a
learned, state-independent log-std.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
from torch import nn

from .features import N_E, N_FO, N_G, N_S, N_XI_TEACHER


@dataclass(frozen=True)
class TeacherConfig:
    d: int = 64
    """Attention width d (query, key, value)."""
    d_g: int = 64
    """Grasp-context width d_g of z_g."""
    d_o: int = 32
    """Object-feature embedding width of φ_o."""
    hidden: tuple = (256, 128)
    pooling: str = "attention"
    """``"attention"`` (the paper) or ``"mean"`` (ablation)."""
    init_log_std: float = -1.0
    n_grasps: int = 64

    def __post_init__(self):
        if self.pooling not in ("attention", "mean"):
            raise ValueError(f"unknown pooling {self.pooling!r}; valid: attention, mean")
        if min(self.d, self.d_g, self.d_o) < 1 or not self.hidden:
            raise ValueError("widths must be >= 1 and hidden non-empty")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> TeacherConfig:
        d = dict(d)
        if "hidden" in d:
            d["hidden"] = tuple(d["hidden"])
        return cls(**d)


def mlp(sizes, act=nn.ELU, out_act=None) -> nn.Sequential:
    layers = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(act())
        elif out_act is not None:
            layers.append(out_act())
    return nn.Sequential(*layers)


class GraspAttention(nn.Module):
    """Single-head scaled dot-product attention of a state query over grasp candidates."""

    def __init__(self, d_query_in: int, d_grasp: int, d: int, d_g: int, pooling: str = "attention"):
        super().__init__()
        self.d, self.pooling = d, pooling
        self.W_q = nn.Linear(d_query_in, d, bias=False)
        self.W_k = nn.Linear(d_grasp, d, bias=False)
        self.W_v = nn.Linear(d_grasp, d, bias=False)
        self.W_o = nn.Linear(d, d_g, bias=False)

    def weights(self, x: torch.Tensor, G: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """α (B, N): zero on masked candidates; uniform over none when all are masked."""
        valid = mask > 0.5
        if self.pooling == "mean":
            logits = torch.zeros(G.shape[:2], dtype=G.dtype, device=G.device)
        else:
            q = self.W_q(x)                                           # (B, d)
            k = self.W_k(G)                                           # (B, N, d)
            logits = (k @ q.unsqueeze(-1)).squeeze(-1) / math.sqrt(self.d)
        logits = logits.masked_fill(~valid, float("-inf"))
        alpha = torch.softmax(logits, dim=-1)
        return torch.nan_to_num(alpha, nan=0.0)  # a row with no valid candidate: all zero

    def forward(self, x, G, mask):
        alpha = self.weights(x, G, mask)
        v = self.W_v(G)
        z = (alpha.unsqueeze(-1) * v).sum(dim=1)
        return self.W_o(z), alpha


class TeacherNet(nn.Module):
    """Actor (grasp attention + head) and critic. Inputs are the ``TeacherFeaturizer`` dict
    batched: ``f_o (B,16) s (B,7) e (B,9) xi (B,11) G (B,N,14) G_mask (B,N)``."""

    def __init__(self, config: TeacherConfig | None = None):
        super().__init__()
        c = self.config = config or TeacherConfig()
        self.phi_o = mlp([N_FO, c.d_o, c.d_o])
        d_state = c.d_o + N_S + N_E + N_XI_TEACHER
        self.attention = GraspAttention(d_state, N_G, c.d, c.d_g, c.pooling)
        self.head = mlp([d_state + c.d_g, *c.hidden, 9], out_act=nn.Tanh)
        self.critic_attention = GraspAttention(d_state, N_G, c.d, c.d_g, c.pooling)
        self.critic = mlp([d_state + c.d_g, *c.hidden, 1])
        self.log_std = nn.Parameter(torch.full((9,), float(c.init_log_std)))

    def _state(self, obs: dict) -> torch.Tensor:
        return torch.cat([self.phi_o(obs["f_o"]), obs["s"], obs["e"], obs["xi"]], dim=-1)

    def forward(self, obs: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """``(u (B, 9) in [-1, 1], α (B, N))``."""
        x = self._state(obs)
        z_g, alpha = self.attention(x, obs["G"], obs["G_mask"])
        return self.head(torch.cat([x, z_g], dim=-1)), alpha

    def value(self, obs: dict) -> torch.Tensor:
        x = self._state(obs).detach()
        z_g, _ = self.critic_attention(x, obs["G"], obs["G_mask"])
        return self.critic(torch.cat([x, z_g], dim=-1)).squeeze(-1)

    def distribution(self, obs: dict) -> torch.distributions.Normal:
        mean, _ = self(obs)
        return torch.distributions.Normal(mean, self.log_std.exp().expand_as(mean))
