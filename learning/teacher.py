"""The grasp-aware privileged teacher (paper, "Grasp-Aware Privileged Teacher").

::

    q   = W_q [φ_o(f_o), s, e, ξ]                 k_i = W_k g_i      v_i = W_v g_i
    α_i = softmax_i(q·k_i / √d)   (invalid candidates masked: α_i = 0)
    z_g = W_o Σ_i α_i v_i
    u   = π_T([φ_o(f_o), s, e, ξ, z_g])           (9-D normalized command, tanh-bounded)

``head="pointer"`` (not in the paper: the paper's head, cloned from the classical oracle, puts
the hand ~2 cm off where a grasp needs 5 mm) adds a second head::

    k = argmax_i α_i                    (in training: the expert's candidate)
    [o_pre, o_grasp, gate, stage, r] = π_P([φ_o(f_o), s, e, ξ, z_g, g_k, h_k, gate⁻, stage⁻])

with ``h_k`` the hand in candidate ``k``'s frame (``hand_in_candidate``) and the previous
step's gate and stage as 0/1 (the expert's in training). While ``σ(gate) > ½`` the hand's part
of the command (Δp, ΔRPY) moves toward candidate ``k`` in its rotation, shifted in its frame by
``0.1·o_pre`` m (its pre-grasp) or, while ``σ(stage) > ½``, by ``0.1·o_grasp`` m at most
``grasp_speed`` per step (the slow final advance, then the close)
(``learning.features.pointer_command``), and the gripper and base commands are ``tanh r``;
otherwise ``u`` is the command. The attention then both conditions the command and names the
grasp. Trained with cross-entropy of the attention logits on the expert's candidate, MSE on the
labelled stage's offset and on (g, v, ω), BCE on the gate and the stage
(``learning.dagger.pointer_loss``). Why each piece (each seen in traces of a trained model):

- offsets per stage, not one regressed offset: the expert's pre-grasp sits ~10 cm back along
  the approach and its grasp at ~0, and one regression averaged the two near the switch;
- ``h_k``: whether the hand stands at the pre-grasp is then near-linear in the inputs;
- the previous gate and stage: the expert is a state machine, and whether it is past its
  alignment or its pre-grasp is not in the current state alone (without them the gate
  flickered open and shut from one step to the next, 33 cm from the pre-grasp);
- its own (g, v, ω): the direct head, trained on every step, let the base creep backwards at
  1–4 cm/s while the hand sought its pre-grasp (the expert stands still there).

At inference the stage follows ``stage_rule`` (``learning.policies.TeacherPolicy``; default
``"arrive"``: it also switches when the hand stands at the pointed pre-grasp, the classical
expert's own test, and then stays switched), and the jaws close by ``close_rule`` (default
``"arrive"``: when the hand stands at the pointed grasp, by the expert's CLOSE test; then the
lift follows with the gate shut).

``lift_head=True`` (with the pointer head): in the lift, once the jaws are latched shut
(``close_rule="arrive"``) or hold the object with the gate shut, the hand's command moves toward
a pose predicted in the frame of the *anchor*, the goal's pose at the lift's first step (fixed
in the world)::

    [p, r₆] = π_L([φ_o(f_o), s, e, ξ, z_g, a, h_a])      target = a · [R(r₆), p]

with ``a`` the anchor in the arm-base frame (``learning.features.anchor_row``) and ``h_a`` the
hand in its frame (``hand_in_candidate``), trained with MSE on the classical expert's lift
waypoints in the frame of its grasp pose (``learning.dagger.lift_loss``; the expert lifts
straight up 3 cm, then along a joint-space line to a tilted, drawn-in pose that its IK
reaches). Why: the direct head's lift integrated roll and yaw increments at the hand's
near-top-down pitch, where the two turn about nearly the same axis, and spun the hand until
the whole-body QP failed.

``free_target=True`` (with the pointer head): while the gate is shut the hand's command moves
toward a pose ``[p, r₆] = π_F([φ_o(f_o), s, e, ξ, z_g])`` in the arm-base frame (``r₆`` two
rotation columns, Gram–Schmidt), trained with MSE on the expert's target pose of every step
(``ptr_free``). The direct head integrates its own increments: while walking to the table its
small rotation errors accumulated into the goal until the arm faulted or hit the table. No
gain has been measured (``docs/results/archive/learning-design-notes.md``).

``pooling="mean"`` is the ablation without grasp attention: α uniform over the valid
candidates (the same projections and head, no state conditioning). A separate critic MLP on
the same inputs serves PPO; the action distribution is a diagonal Gaussian around ``u`` with a
learned, state-independent log-std. A pointer head's command is not such a mean (it goes
through the candidate's frame, the stage and close rules): PPO fine-tunes its two decisions
instead, the gate (Bernoulli of ``σ(gate / T_g)``) and the candidate it opens on (softmax of
the attention logits over ``T_p``), with the rest anchored to the network it started from
(``learning.ppo.DecisionPPO``; the rollouts draw them through ``TeacherPolicy.explore``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
from torch import nn

from .features import N_E, N_FO, N_G, N_S, N_XI_TEACHER


STAGE_RULES = ("learned", "latch", "arrive")
"""How a pointer-head policy switches to the final advance (``TeacherPolicy.stage_rule``)."""

CLOSE_RULES = ("learned", "arrive")
"""How a pointer-head policy closes the jaws (``TeacherPolicy.close_rule``)."""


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
    head: str = "direct"
    """``"direct"`` (the paper: the head's 9-D command) or ``"pointer"`` (module docstring)."""
    grasp_speed: float = 0.012
    """[m/step] cap of the pointer head's slow final advance (the classical ``grasp_speed``)."""
    stage_rule: str = "arrive"
    """Pointer head only: how the policy switches from the pre-grasp to the final advance
    (``learning.policies.TeacherPolicy.stage_rule``: ``"learned"``, ``"latch"``, ``"arrive"``)."""
    close_rule: str = "arrive"
    """Pointer head only: when the jaws close (``learning.policies.TeacherPolicy.close_rule``:
    ``"learned"``, the gripper command of the head at every step; ``"arrive"``, also when the
    hand stands at the pointed grasp, latched, then the lift with the gate shut)."""
    free_target: bool = False
    """Pointer head only: while the gate is shut, the hand's command moves toward a pose the
    ``target_head`` predicts (position, two rotation columns, arm-base frame) instead of the
    direct head's increments (module docstring)."""

    lift_head: bool = False
    """Pointer head only: in the lift (the jaws latched shut by ``close_rule="arrive"``, or
    holding the object with the gate shut) the hand moves toward a pose the ``lift_head``
    predicts in the frame of the hand's pose at the close (the *anchor*), instead of the direct
    head's increments (module docstring)."""

    table_face: bool = False
    """ξ also holds the distance from the arm base to the table's front face
    (``learning.features.table_face_distance``, privileged), on which the classical expert
    stops its approach."""

    d_extra: int = 0
    """Width of an extra per-step input ``z`` appended to the state ``[φ_o(f_o), s, e, ξ]``
    (0: none). The pointer student (``learning.student``, ``StudentConfig.pointer``) feeds its
    GRU's output here: the attention's query and every head then also read the visual memory."""

    def __post_init__(self):
        if self.pooling not in ("attention", "mean"):
            raise ValueError(f"unknown pooling {self.pooling!r}; valid: attention, mean")
        if self.head not in ("direct", "pointer"):
            raise ValueError(f"unknown head {self.head!r}; valid: direct, pointer")
        if self.stage_rule not in STAGE_RULES:
            raise ValueError(f"unknown stage_rule {self.stage_rule!r}; valid: {', '.join(STAGE_RULES)}")
        if self.close_rule not in CLOSE_RULES:
            raise ValueError(f"unknown close_rule {self.close_rule!r}; valid: {', '.join(CLOSE_RULES)}")
        if self.free_target and self.head != "pointer":
            raise ValueError("free_target needs head='pointer'")
        if self.lift_head and self.head != "pointer":
            raise ValueError("lift_head needs head='pointer'")
        if self.head == "pointer" and self.pooling != "attention":
            raise ValueError("head='pointer' points with the grasp attention: it needs pooling='attention'")
        if self.d_extra < 0:
            raise ValueError("d_extra must be >= 0")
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


N_HAND = 12
"""Features of the hand in the pointed candidate's frame (``hand_in_candidate``)."""

N_ANCHOR = 9
"""The lift's anchor: the hand's pose at the close (position, first and third rotation
columns, arm-base frame; ``learning.features.anchor_row``)."""


def hand_in_candidate(g: torch.Tensor, e: torch.Tensor, xi: torch.Tensor) -> torch.Tensor:
    """(B, 12): the measured EE position, the accumulated goal position and the EE's first two
    rotation columns, in the frame of candidate rows ``g`` (B, ≥ 9) (x approach, z closing,
    ``learning.features.candidate_frame``; a lift anchor's row the same way). Whether the hand stands at the pre-grasp is then a
    near-linear function of these, not a product of the candidate's axes with positions."""
    x, z = g[:, 3:6], g[:, 6:9]
    R = torch.stack([x, torch.cross(z, x, dim=-1), z], dim=-1)          # (B, 3, 3) columns
    Rt = R.transpose(1, 2)
    p = g[:, 0:3]
    ee = (Rt @ (e[:, 0:3] - p).unsqueeze(-1)).squeeze(-1)
    goal = (Rt @ (xi[:, 0:3] - p).unsqueeze(-1)).squeeze(-1)
    ex = (Rt @ e[:, 3:6].unsqueeze(-1)).squeeze(-1)
    ey = (Rt @ e[:, 6:9].unsqueeze(-1)).squeeze(-1)
    return torch.cat([ee, goal, ex, ey], dim=-1)


def _masked_softmax(logits: torch.Tensor) -> torch.Tensor:
    """Softmax over the last axis; a row with every entry −inf (no valid candidate) is all zero."""
    return torch.nan_to_num(torch.softmax(logits, dim=-1), nan=0.0)


class GraspAttention(nn.Module):
    """Single-head scaled dot-product attention of a state query over grasp candidates."""

    def __init__(self, d_query_in: int, d_grasp: int, d: int, d_g: int, pooling: str = "attention"):
        super().__init__()
        self.d, self.pooling = d, pooling
        self.W_q = nn.Linear(d_query_in, d, bias=False)
        self.W_k = nn.Linear(d_grasp, d, bias=False)
        self.W_v = nn.Linear(d_grasp, d, bias=False)
        self.W_o = nn.Linear(d, d_g, bias=False)

    def logits(self, x: torch.Tensor, G: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Attention logits (B, N) q·k/√d, −inf on masked candidates (zeros before masking
        for ``pooling="mean"``)."""
        if self.pooling == "mean":
            logits = torch.zeros(G.shape[:2], dtype=G.dtype, device=G.device)
        else:
            q = self.W_q(x)                                           # (B, d)
            k = self.W_k(G)                                           # (B, N, d)
            logits = (k @ q.unsqueeze(-1)).squeeze(-1) / math.sqrt(self.d)
        return logits.masked_fill(~(mask > 0.5), float("-inf"))

    def pool(self, x, G, mask):
        """``(z_g, α, logits)``; α (B, N) is zero on masked candidates (all zero in a row with
        none valid)."""
        logits = self.logits(x, G, mask)
        alpha = _masked_softmax(logits)
        z = (alpha.unsqueeze(-1) * self.W_v(G)).sum(dim=1)
        return self.W_o(z), alpha, logits

    def forward(self, x, G, mask):
        z_g, alpha, _ = self.pool(x, G, mask)
        return z_g, alpha


class TeacherNet(nn.Module):
    """Actor (grasp attention + head) and critic. Inputs are the ``TeacherFeaturizer`` dict
    batched: ``f_o (B,16) s (B,7) e (B,9) xi (B,11) G (B,N,14) G_mask (B,N)``."""

    def __init__(self, config: TeacherConfig | None = None):
        super().__init__()
        c = self.config = config or TeacherConfig()
        self.phi_o = mlp([N_FO, c.d_o, c.d_o])
        d_state = self.d_state = c.d_o + N_S + N_E + N_XI_TEACHER + int(c.table_face) + c.d_extra
        self.attention = GraspAttention(d_state, N_G, c.d, c.d_g, c.pooling)
        self.head = mlp([d_state + c.d_g, *c.hidden, 9], out_act=nn.Tanh)
        self.pointer_head = (mlp([d_state + c.d_g + N_G + N_HAND + 2, *c.hidden, 11])
                             if c.head == "pointer" else None)
        self.target_head = mlp([d_state + c.d_g, *c.hidden, 9]) if c.free_target else None
        self.lift_head = mlp([d_state + c.d_g + N_ANCHOR + N_HAND, *c.hidden, 9]) if c.lift_head else None
        self.critic_attention = GraspAttention(d_state, N_G, c.d, c.d_g, c.pooling)
        self.critic = mlp([d_state + c.d_g, *c.hidden, 1])
        self.log_std = nn.Parameter(torch.full((9,), float(c.init_log_std)))

    def _state(self, obs: dict) -> torch.Tensor:
        parts = [self.phi_o(obs["f_o"]), obs["s"], obs["e"], obs["xi"]]
        if self.config.d_extra:
            parts.append(obs["z"])
        return torch.cat(parts, dim=-1)

    def forward(self, obs: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """``(u (B, 9) in [-1, 1], α (B, N))``."""
        x = self._state(obs)
        z_g, alpha = self.attention(x, obs["G"], obs["G_mask"])
        return self.head(torch.cat([x, z_g], dim=-1)), alpha

    POINTER_OFFSET_SCALE = 0.1
    """[m] the pointer head's offset outputs ``o`` are ``0.1·o`` m (the lift head's too)."""

    def pointer(self, obs: dict, index: torch.Tensor | None = None, prev: torch.Tensor | None = None,
                anchor: torch.Tensor | None = None) -> dict:
        """The pointer head (``head="pointer"`` only): ``{"u" (B, 9), "alpha" (B, N), "logits"
        (B, N) attention logits (−inf on invalid candidates), "index" (B,) the candidate the
        offsets refer to, "offset_pre", "offset_grasp" (B, 3) [m], "gate" (B,), "stage" (B,),
        "rest" (B, 3) the gripper and base commands (g, v, ω) in [-1, 1]}`` (gate and stage as
        logits); with ``free_target`` also ``"free_p" (B, 3)`` [m] and ``"free_r6" (B, 6)``.
        ``index`` (B,) names the candidate (training: the expert's; −1 entries and None:
        argmax α); ``prev`` (B, 2) is the previous step's (gate open, grasp stage) as 0/1 (None:
        zeros, as at an episode's start). With a lift head and ``anchor`` (B, 9) (the hand's
        pose at the close in the arm-base frame: position, first and third rotation columns,
        ``learning.features.anchor_row``) also ``"lift_p" (B, 3)`` [m] and ``"lift_r6" (B, 6)``:
        the lift's target in the anchor's frame (position, first two rotation columns)."""
        if self.pointer_head is None:
            raise ValueError("this teacher has no pointer head (config head='direct')")
        x = self._state(obs)
        G = obs["G"]
        z_g, alpha, logits = self.attention.pool(x, G, obs["G_mask"])
        k = alpha.argmax(dim=-1)
        if index is not None:
            index = index.long()
            k = torch.where(index >= 0, index, k)
        g_k = G[torch.arange(len(k), device=G.device), k]
        h = torch.cat([x, z_g], dim=-1)
        if prev is None:
            prev = torch.zeros(len(k), 2, dtype=G.dtype, device=G.device)
        o = self.pointer_head(torch.cat([h, g_k, hand_in_candidate(g_k, obs["e"], obs["xi"]), prev], dim=-1))
        out = {}
        if self.target_head is not None:
            t = self.target_head(h)
            out = {"free_p": t[:, 0:3], "free_r6": t[:, 3:9]}
        if self.lift_head is not None and anchor is not None:
            a = anchor.to(G.dtype)
            t = self.lift_head(torch.cat([h, a, hand_in_candidate(a, obs["e"], obs["xi"])], dim=-1))
            out.update(lift_p=t[:, 0:3] * self.POINTER_OFFSET_SCALE, lift_r6=t[:, 3:9])
        return {**out, "u": self.head(h), "alpha": alpha, "logits": logits, "index": k,
                "offset_pre": o[:, 0:3] * self.POINTER_OFFSET_SCALE,
                "offset_grasp": o[:, 3:6] * self.POINTER_OFFSET_SCALE, "gate": o[:, 6], "stage": o[:, 7],
                "rest": torch.tanh(o[:, 8:11])}

    def value(self, obs: dict) -> torch.Tensor:
        x = self._state(obs).detach()
        z_g, _ = self.critic_attention(x, obs["G"], obs["G_mask"])
        return self.critic(torch.cat([x, z_g], dim=-1)).squeeze(-1)

    def distribution(self, obs: dict) -> torch.distributions.Normal:
        mean, _ = self(obs)
        return torch.distributions.Normal(mean, self.log_std.exp().expand_as(mean))
