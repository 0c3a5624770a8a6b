"""The visual student (paper, "Visual Student with Target Hold Memory and Temporal Memory
Attention") and its ablation variants.

Per view a small CNN φ_v encodes the 96×54 mask·depth image (channels: target mask, depth /
3 m on the target). Descriptors, reliabilities, the THM hold and the recovery hypothesis come
from ``perception`` through ``learning.features.StudentFeaturizer``.

Temporal Memory Attention over ``T = {T^f_{t−L+1:t}, T^w_{t−L+1:t}, T^mem_t, T^rec_t}`` (L = 4)::

    x_i = P_{src(i)} tok_i + E_src[src(i)] + E_time[age(i)]      (source-specific projections)
    Z   = TransformerEncoder(x, key_padding_mask = invalid)
    β_i = softmax_i(w_β·Z_i)  over valid tokens
    τ̂   = Σ β_i τ_i            m = Σ β_i Z_i          γ = Σ β over each source (f, w, mem, rec)

A learned *null* token, always valid, is appended so that a step where every token is invalid
(no view has ever seen the target) still has something to attend to; its τ is 0 and its β
share goes to no source.

GRU policy: ``x^S = [z_f, z_w, τ̂, s, ξ, m, γ]``, ``h_t = GRU(x^S, h_{t−1})``, ``u = ψ(h_t)``
(tanh-bounded). Variants (``StudentConfig.variant``), the rows of the paper's ablation:

- ``cnn``  VBC-like: φ_v on the *current* degraded images, GRU over ``[z_f, z_w, s, ξ]``;
- ``thm``  φ_v on the THM-held images, plus the memory and recovery tokens' features
  (descriptor, confidence, validity, age, freshness), no TMA;
- ``tma``  THM + TMA: the full student above.

``pointer`` (not in the paper; a ``learning.teacher.TeacherConfig`` dict): the GRU's output
``h_t`` does not go to a direct head but into the teacher's pointer machinery, as the extra
input ``z`` of a ``TeacherNet`` with the pointer head (``TeacherConfig.d_extra``): its grasp
attention over the object's candidates placed at the *estimated* object pose (a classical
estimator's from the degraded views, ``StudentConfig.estimator``, ``thm`` by default;
``devigrasp.policies.estimated``), its pointer,
lift and direct heads. Why: the direct head above regresses the 9-D command, and every model
trained so (the paper-head teacher too) made 0 % on the bench: its hand was ~2 cm off where a
grasp needs 5 mm. The pointer teacher's precision comes from the candidate set; the student's
visual memory then has to correct the estimate's error, not to regress a pose. The pointer
part can start from a trained pointer teacher (``init_pointer_from_teacher``: its weights,
the columns that read ``z`` zero, so the untrained student is the teacher on the estimate).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from .features import N_S, N_XI_STUDENT, TOKEN_DIM
from .teacher import TeacherConfig, TeacherNet, mlp

VARIANTS = ("cnn", "thm", "tma")
FREE_ARMS = ("inner", "estimator", "approach")
"""``StudentConfig.free_arm``'s choices."""


@dataclass(frozen=True)
class StudentConfig:
    variant: str = "tma"
    d_view: int = 64
    """CNN feature width per view (z_f, z_w)."""
    d_model: int = 32
    """TMA token width."""
    n_heads: int = 2
    n_layers: int = 1
    window: int = 4
    """L, steps per camera in TMA."""
    hidden: int = 128
    """GRU width."""
    head: tuple = (128,)
    pointer: dict | None = None
    """``learning.teacher.TeacherConfig`` fields of the pointer part (module docstring); its
    ``head`` is ``"pointer"`` and its ``d_extra`` the GRU's width (both set here). None: the
    paper's direct head."""
    estimator: str = "thm"
    """Pointer student: the ``perception`` estimator (``perception.ESTIMATORS``) whose object
    pose its candidates sit at (``devigrasp.policies.estimated``). The ablation's "+ GA" row
    sets ``raw``: no Target Hold Memory in the views nor in the estimate."""
    free_arm: str = "inner"
    """Pointer student: who moves the hand's goal (the command's first six values) while its
    gate is shut and its jaws open (``devigrasp.policies.estimated``): ``"inner"``, its own
    free command; ``"estimator"``, the estimator's classical policy (its base and gripper
    commands still the student's); ``"approach"``, the classical policy's until the student's
    gate first opens, its own after."""

    def __post_init__(self):
        if self.variant not in VARIANTS:
            raise ValueError(f"unknown student variant {self.variant!r}; valid: {', '.join(VARIANTS)}")
        if self.d_model % self.n_heads:
            raise ValueError("d_model must be a multiple of n_heads")
        if self.pointer is not None:
            if not isinstance(self.pointer, dict):
                raise ValueError("pointer must be a dict of TeacherConfig fields or null")
            self.pointer_config()  # validates the fields
        from perception import ESTIMATORS  # noqa: PLC0415  (learning <- perception only)

        if self.estimator not in ESTIMATORS:
            raise ValueError(f"unknown student estimator {self.estimator!r}; valid: {', '.join(ESTIMATORS)}")
        if self.free_arm not in FREE_ARMS:
            raise ValueError(f"unknown student free_arm {self.free_arm!r}; valid: {', '.join(FREE_ARMS)}")
        if self.free_arm != "inner" and self.pointer is None:
            raise ValueError(f"free_arm {self.free_arm!r} needs a pointer student (model.pointer); "
                             "a direct-head student drives its arm itself")

    def pointer_config(self) -> TeacherConfig | None:
        """The ``TeacherConfig`` of the pointer part, or None."""
        if self.pointer is None:
            return None
        d = {k: v for k, v in self.pointer.items() if k not in ("head", "d_extra")}
        return TeacherConfig.from_dict({**d, "head": "pointer", "d_extra": self.hidden})

    def to_dict(self) -> dict:
        d = asdict(self)
        d["head"] = list(self.head)
        if self.pointer is not None:
            d["pointer"] = {k: v for k, v in self.pointer_config().to_dict().items() if k != "d_extra"}
        return d

    @classmethod
    def from_dict(cls, d: dict) -> StudentConfig:
        d = dict(d)
        if "head" in d:
            d["head"] = tuple(d["head"])
        return cls(**d)


class ViewCNN(nn.Module):
    """φ_v: (B, H, W) uint8 mask·depth → (B, d); ~1.3 M multiply-adds per 96×54 image."""

    def __init__(self, d: int = 64):
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(2, 8, 5, stride=2, padding=2), nn.ELU(),      # 27 x 48
            nn.Conv2d(8, 16, 3, stride=2, padding=1), nn.ELU(),     # 14 x 24
            nn.Conv2d(16, 32, 3, stride=2, padding=1), nn.ELU(),    # 7 x 12
            nn.AdaptiveAvgPool2d((3, 4)), nn.Flatten(), nn.Linear(32 * 12, d), nn.ELU(),
        )

    @staticmethod
    def channels(img: torch.Tensor) -> torch.Tensor:
        x = img.float()
        mask = (x > 0).float()
        depth = ((x - 2.0).clamp(min=0.0) / 253.0) * (x >= 2).float()
        return torch.stack([mask, depth], dim=1)

    def forward(self, img: torch.Tensor) -> torch.Tensor:
        return self.net(self.channels(img))


class TemporalMemoryAttention(nn.Module):
    """TMA over ``2L + 2`` tokens (+ the null token); see the module docstring."""

    def __init__(self, window: int = 4, d_model: int = 32, n_heads: int = 2, n_layers: int = 1):
        super().__init__()
        self.L = window
        self.proj = nn.ModuleList([nn.Linear(TOKEN_DIM, d_model) for _ in range(4)])  # f, w, mem, rec
        self.source = nn.Embedding(5, d_model)  # f, w, mem, rec, null
        self.time = nn.Embedding(window + 1, d_model)  # camera ages L-1..0; index L: "now" (mem/rec/null)
        self.null = nn.Parameter(torch.zeros(d_model))
        layer = nn.TransformerEncoderLayer(d_model, n_heads, dim_feedforward=2 * d_model, dropout=0.0,
                                           batch_first=True)
        self.encoder = nn.TransformerEncoder(layer, n_layers, enable_nested_tensor=False)
        self.w_beta = nn.Linear(d_model, 1, bias=False)
        L = window
        src = [0] * L + [1] * L + [2, 3, 4]
        age = list(range(L)) * 2 + [L, L, L]  # position within the window, oldest first
        self.register_buffer("src_ids", torch.tensor(src), persistent=False)
        self.register_buffer("time_ids", torch.tensor(age), persistent=False)

    def forward(self, tokens: torch.Tensor, valid: torch.Tensor, tau: torch.Tensor):
        """tokens (B, 2L+2, F), valid (B, 2L+2) bool, tau (B, 2L+2, 3) →
        ``(τ̂ (B, 3), m (B, d), γ (B, 4), β (B, 2L+3))``."""
        B, L = tokens.shape[0], self.L
        parts = [self.proj[0](tokens[:, :L]), self.proj[1](tokens[:, L:2 * L]),
                 self.proj[2](tokens[:, 2 * L:2 * L + 1]), self.proj[3](tokens[:, 2 * L + 1:2 * L + 2]),
                 self.null.expand(B, 1, -1)]
        x = torch.cat(parts, dim=1) + self.source(self.src_ids) + self.time(self.time_ids)
        valid = torch.cat([valid.bool(), torch.ones(B, 1, dtype=torch.bool, device=valid.device)], dim=1)
        Z = self.encoder(x, src_key_padding_mask=~valid)
        logits = self.w_beta(Z).squeeze(-1).masked_fill(~valid, float("-inf"))
        beta = torch.softmax(logits, dim=-1)
        tau = torch.cat([tau, torch.zeros(B, 1, 3, dtype=tau.dtype, device=tau.device)], dim=1)
        tau_hat = (beta.unsqueeze(-1) * tau).sum(1)
        m = (beta.unsqueeze(-1) * Z).sum(1)
        gamma = torch.stack([beta[:, :L].sum(1), beta[:, L:2 * L].sum(1), beta[:, 2 * L], beta[:, 2 * L + 1]], dim=1)
        return tau_hat, m, gamma, beta


class StudentNet(nn.Module):
    """Inputs (``StudentFeaturizer`` dicts, batched over a leading (B, T)): ``img`` or ``held``
    (B, T, 2, H, W) uint8, ``tokens`` (B, T, 2L+2, F), ``token_valid``, ``token_tau``, ``s``,
    ``xi``. ``forward(batch, h0)`` → ``(u (B, T, 9), h_T)``."""

    def __init__(self, config: StudentConfig | None = None):
        super().__init__()
        c = self.config = config or StudentConfig()
        self.cnn = nn.ModuleList([ViewCNN(c.d_view), ViewCNN(c.d_view)])
        n_in = 2 * c.d_view + N_S + N_XI_STUDENT
        if c.variant == "thm":
            n_in += 2 * 7
        elif c.variant == "tma":
            self.tma = TemporalMemoryAttention(c.window, c.d_model, c.n_heads, c.n_layers)
            n_in += 3 + c.d_model + 4
        self.gru = nn.GRU(n_in, c.hidden, batch_first=True)
        pc = c.pointer_config()
        self.pointer_net = TeacherNet(pc) if pc is not None else None
        self.head = mlp([c.hidden, *c.head, 9], out_act=nn.Tanh) if pc is None else None

    @property
    def image_key(self) -> str:
        return "img" if self.config.variant == "cnn" else "held"

    def encode(self, batch: dict) -> tuple[torch.Tensor, dict]:
        """GRU inputs (B, T, n_in) and diagnostics (β, γ for ``tma``)."""
        imgs = batch[self.image_key]
        B, T = imgs.shape[:2]
        flat = imgs.reshape(B * T, *imgs.shape[2:])
        z = [self.cnn[v](flat[:, v]).reshape(B, T, -1) for v in range(2)]
        parts = z + [batch["s"], batch["xi"]]
        info = {}
        if self.config.variant == "thm":
            tok = batch["tokens"]
            parts += [tok[:, :, -2, :7], tok[:, :, -1, :7]]
        elif self.config.variant == "tma":
            n = batch["tokens"].shape[2]
            tau_hat, m, gamma, beta = self.tma(batch["tokens"].reshape(B * T, n, -1),
                                               batch["token_valid"].reshape(B * T, n),
                                               batch["token_tau"].reshape(B * T, n, 3))
            parts += [tau_hat.reshape(B, T, 3), m.reshape(B, T, -1), gamma.reshape(B, T, 4)]
            info = {"beta": beta.reshape(B, T, -1), "gamma": gamma.reshape(B, T, 4)}
        return torch.cat(parts, dim=-1), info

    def recurrent(self, batch: dict, h0: torch.Tensor | None = None):
        """``(h_t (B, T, hidden), h_T)``: the GRU's outputs over a batch of sequences."""
        x, _ = self.encode(batch)
        return self.gru(x, h0)

    def forward(self, batch: dict, h0: torch.Tensor | None = None):
        if self.head is None:
            raise ValueError("a pointer student has no direct head: run recurrent(), then pointer_net.pointer()")
        y, h = self.recurrent(batch, h0)
        return self.head(y), h

    def initial_state(self, batch_size: int = 1) -> torch.Tensor:
        return torch.zeros(1, batch_size, self.config.hidden)

    def step(self, batch: dict, h: torch.Tensor | None, reset: torch.Tensor | None = None):
        """One step for B parallel streams (inputs (B, ...), no T); ``reset`` (B,) bool zeroes
        the hidden state of the streams that start a new episode."""
        if h is None:
            h = self.initial_state(next(iter(batch.values())).shape[0])
        if reset is not None:
            h = h * (~reset.bool()).float().view(1, -1, 1)
        u, h = self({k: v.unsqueeze(1) for k, v in batch.items()}, h)
        return u[:, 0], h

    def recurrent_step(self, batch: dict, h: torch.Tensor | None):
        """One step of ``recurrent`` for B streams: ``(h_t (B, hidden), h)``."""
        y, h = self.recurrent({k: v.unsqueeze(1) for k, v in batch.items()}, h)
        return y[:, 0], h


def init_pointer_from_teacher(student: StudentNet, teacher: TeacherNet) -> None:
    """Copy a trained pointer teacher's weights into a pointer student's ``pointer_net``: every
    tensor of the same shape as is; every linear layer that reads the state gets the teacher's
    columns around zero columns for ``z`` (the state is ``[φ_o, s, e, ξ, z]`` followed, in the
    heads, by what the teacher read after its state), so the untrained student acts as the
    teacher would on the same (estimated) candidates. Raises ``ValueError`` when the two
    pointer configs differ in anything but ``d_extra``."""
    net = student.pointer_net
    if net is None:
        raise ValueError("this student has no pointer part (StudentConfig.pointer is null)")
    a = {k: v for k, v in net.config.to_dict().items() if k not in ("d_extra", "init_log_std")}
    b = {k: v for k, v in teacher.config.to_dict().items() if k not in ("d_extra", "init_log_std")}
    if a != b or teacher.config.d_extra:
        diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
        raise ValueError(f"the teacher's config differs from the student's pointer config in {diff or ['d_extra']}")
    d_old, extra = teacher.d_state, net.config.d_extra
    src = teacher.state_dict()
    out = {}
    for k, v in net.state_dict().items():
        w = src[k]
        if w.shape == v.shape:
            out[k] = w.clone()
        elif w.dim() == 2 and v.shape[0] == w.shape[0] and v.shape[1] == w.shape[1] + extra:
            out[k] = torch.cat([w[:, :d_old], torch.zeros(w.shape[0], extra, dtype=w.dtype), w[:, d_old:]], dim=1)
        else:
            raise ValueError(f"cannot map the teacher's {k} {tuple(w.shape)} onto {tuple(v.shape)}")
    net.load_state_dict(out)
