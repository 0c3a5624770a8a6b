"""TMA fusion network: attention over the last B pose-measurement slots and H hypothesis tokens
(``perception.tma``).

``TmaFusionNet(features (N, B + H, F), mask (N, B + H)) -> (position (N, 3), yaw_cs (N, 2), log_var (N, 4))``:
features are normalized by the training data's statistics (buffers, so the exported graph
carries them), empty slots (mask 0) are zeroed and masked out of every attention, so what they
hold cannot change the outputs; a learned always-present *null* slot keeps the softmax defined
when few slots are filled. ``position`` is the object's offset [m] from the anchor in the
frame of ``perception.tma.SlotBuffer.features``: a reliability-weighted average of the tokens'
offsets (a learned softmax over the filled tokens and the null slot, which stands for the
anchor) plus a learned correction (what a moving target did since, a bias no weighting can
express), so that averaging and taking the newest measurement are exact. ``yaw_cs`` is the
direction (cos, sin) of k·(yaw − frame yaw), k = 2π / symmetry period; ``log_var`` the
log-variances of x, y, z [m²] and of that angle [rad²]. :func:`tma_loss` is their Gaussian /
von Mises negative log-likelihood.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import torch
from torch import nn

__all__ = ["TmaFusionConfig", "TmaFusionNet", "export_onnx", "tma_loss", "ONNX_OPSET"]

ONNX_OPSET = 17
LOG_VAR_RANGE = (-16.0, 4.0)
"""Clamp of the predicted log-variances: 0.3 mm to 7 m std on position."""
_MASKED = -1e9


@dataclass
class TmaFusionConfig:
    """Shape of the network; ``views`` and ``slots`` must match the data (``perception.tma``)."""

    views: tuple = ("forward", "wrist")
    slots: int = 16
    d_model: int = 48
    heads: int = 4
    layers: int = 2
    ego: bool = True
    hypotheses: dict = field(default_factory=dict)
    """``{estimator: options}`` whose estimates are extra tokens, in token order
    (``perception.tma.Hypotheses``; also given as ``[[name, options], …]``)."""
    correction: bool = True
    """Add the learned correction to the weighted average (False: the average alone)."""

    def __post_init__(self) -> None:
        self.views = tuple(str(v) for v in self.views)
        # token order matters: a list of [name, options] pairs (what to_dict writes, since
        # JSON writers may sort a mapping's keys) or a mapping in order
        items = self.hypotheses.items() if isinstance(self.hypotheses, dict) else self.hypotheses
        self.hypotheses = {str(k): dict(v or {}) for k, v in items}
        if self.slots < 1 or self.layers < 0 or self.heads < 1 or self.d_model % self.heads:
            raise ValueError(f"need slots >= 1, layers >= 0, heads >= 1 dividing d_model; got {self}")

    @property
    def n_features(self) -> int:
        from perception.tma import feature_names

        return len(feature_names(self.views, list(self.hypotheses)))

    @property
    def tokens(self) -> int:
        """Slots plus hypothesis tokens: the network's input length."""
        return self.slots + len(self.hypotheses)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["views"] = list(self.views)
        d["hypotheses"] = [[k, v] for k, v in self.hypotheses.items()]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "TmaFusionConfig":
        known = {f.name for f in fields(cls)}
        bad = sorted(set(d) - known)
        if bad:
            raise ValueError(f"unknown TMA fusion config keys {bad}; valid: {sorted(known)}")
        return cls(**d)


class _MaskedAttention(nn.Module):
    """Multi-head attention of ``queries`` over ``keys`` where ``key_mask`` is 1 (plain ops, so
    the ONNX graph is the same computation)."""

    def __init__(self, d: int, heads: int) -> None:
        super().__init__()
        self.h, self.dh = heads, d // heads
        self.q, self.k, self.v, self.o = (nn.Linear(d, d) for _ in range(4))

    def forward(self, queries: torch.Tensor, keys: torch.Tensor, key_mask: torch.Tensor) -> torch.Tensor:
        n, lq, d = queries.shape
        lk = keys.shape[1]
        q = self.q(queries).reshape(n, lq, self.h, self.dh).transpose(1, 2)
        k = self.k(keys).reshape(n, lk, self.h, self.dh).transpose(1, 2)
        v = self.v(keys).reshape(n, lk, self.h, self.dh).transpose(1, 2)
        scores = q @ k.transpose(-1, -2) / math.sqrt(self.dh)
        scores = torch.where(key_mask[:, None, None, :] > 0.5, scores, torch.full_like(scores, _MASKED))
        out = torch.softmax(scores, dim=-1) @ v
        return self.o(out.transpose(1, 2).reshape(n, lq, d))


class _Block(nn.Module):
    def __init__(self, d: int, heads: int) -> None:
        super().__init__()
        self.n1, self.n2 = nn.LayerNorm(d), nn.LayerNorm(d)
        self.attn = _MaskedAttention(d, heads)
        self.ff = nn.Sequential(nn.Linear(d, 2 * d), nn.GELU(), nn.Linear(2 * d, d))

    def forward(self, x, mask):
        h = self.n1(x)
        x = x + self.attn(h, h, mask)
        return x + self.ff(self.n2(x))


class TmaFusionNet(nn.Module):
    """See the module docstring; ``set_statistics`` before training."""

    def __init__(self, config: TmaFusionConfig) -> None:
        super().__init__()
        self.config = config
        F, d = config.n_features, config.d_model
        self.register_buffer("feat_mean", torch.zeros(F))
        self.register_buffer("feat_std", torch.ones(F))
        self.register_buffer("target_std", torch.ones(3))
        self.embed = nn.Sequential(nn.Linear(F, d), nn.GELU(), nn.Linear(d, d))
        self.null = nn.Parameter(torch.zeros(1, 1, d))
        self.blocks = nn.ModuleList(_Block(d, config.heads) for _ in range(config.layers))
        self.query = nn.Parameter(torch.randn(1, 1, d) * 0.1)
        self.pool = _MaskedAttention(d, config.heads)
        self.head = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, d), nn.GELU(), nn.Linear(d, 9))
        self.weight = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, 1))
        with torch.no_grad():  # the correction starts at zero: the weighted average alone
            self.head[-1].weight[0:3].zero_()
            self.head[-1].bias[0:3].zero_()

    def set_statistics(self, feat_mean, feat_std, target_std) -> None:
        """Per-feature mean and std of the filled slots, per-axis std of the targets [m]."""
        self.feat_mean.copy_(torch.as_tensor(feat_mean, dtype=torch.float32))
        self.feat_std.copy_(torch.as_tensor(feat_std, dtype=torch.float32).clamp_min(1e-6))
        self.target_std.copy_(torch.as_tensor(target_std, dtype=torch.float32).clamp_min(1e-4))

    def forward(self, features: torch.Tensor, mask: torch.Tensor):
        B, F = self.config.tokens, self.config.n_features
        if features.dim() != 3 or features.shape[1:] != (B, F) or mask.shape != features.shape[:2]:
            raise ValueError(f"features must be (N, {B}, {F}) and mask (N, {B}); got {tuple(features.shape)} "
                             f"and {tuple(mask.shape)}")
        filled = mask > 0.5
        x = torch.where(filled[..., None], (features - self.feat_mean) / self.feat_std, torch.zeros_like(features))
        h = self.embed(x)
        n = h.shape[0]
        h = torch.cat([self.null.expand(n, 1, -1), h], dim=1)
        m = torch.cat([torch.ones_like(mask[:, :1]), filled.to(mask.dtype)], dim=1)
        for block in self.blocks:
            h = block(h, m)
        pooled = self.pool(self.query.expand(n, 1, -1), h, m)[:, 0]
        out = self.head(pooled)
        # reliability weights over the slots (the null slot stands for the anchor, offset 0)
        score = self.weight(h)[..., 0]
        score = torch.where(m > 0.5, score, torch.full_like(score, _MASKED))
        w = torch.softmax(score, dim=1)
        slot_pos = torch.where(filled[..., None], features[..., 0:3], torch.zeros_like(features[..., 0:3]))
        average = (w[:, 1:, None] * slot_pos).sum(dim=1)
        position = average + out[:, 0:3] * self.target_std if self.config.correction else average
        yaw_cs = out[:, 3:5]
        log_var = out[:, 5:9]
        log_var = torch.cat([log_var[:, :3] + 2 * torch.log(self.target_std), log_var[:, 3:]], dim=1)
        return position, yaw_cs, log_var.clamp(*LOG_VAR_RANGE)


def tma_loss(position, yaw_cs, log_var, target_position, target_yaw_cs, has_yaw, yaw_weight: float = 1.0,
             scale=None):
    """Mean NLL: Gaussian on the position (per-axis variance), von Mises on the yaw angle
    (κ = exp(−log_var), counted where ``has_yaw``); returns ``(loss, parts dict)``.

    scale: per-axis position scale [m] (the targets' ``target_std``): given, the position
    itself is fitted by the L1 error over it (the median, which a likelihood that down-weights
    the hard samples does not give) and the variances by the NLL of the detached position."""
    lv = log_var[:, :3]
    if scale is None:
        pos_nll = 0.5 * ((position - target_position) ** 2 * torch.exp(-lv) + lv).sum(dim=1)
    else:
        err = position - target_position
        pos_nll = (err.abs() / scale).sum(dim=1) + 0.5 * (err.detach() ** 2 * torch.exp(-lv) + lv).sum(dim=1)
    u = yaw_cs / (yaw_cs.norm(dim=1, keepdim=True) + 1e-6)
    cos_err = (u * target_yaw_cs).sum(dim=1)
    lvy = log_var[:, 3]
    yaw_nll = (torch.exp(-lvy) * (1.0 - cos_err) + 0.5 * lvy) * has_yaw
    n_yaw = has_yaw.sum().clamp_min(1.0)
    loss = pos_nll.mean() + yaw_weight * yaw_nll.sum() / n_yaw
    return loss, {"pos_nll": float(pos_nll.mean().detach()), "yaw_nll": float((yaw_nll.sum() / n_yaw).detach())}


def export_onnx(model: TmaFusionNet, path, opset: int = ONNX_OPSET, meta: dict | None = None) -> Path:
    """Write ``path`` (.onnx, batch dimension dynamic) and its ``.onnx.json`` sidecar, what
    ``perception.tma.TmaEstimator`` reads. Returns the ``.onnx`` path. Needs the ``onnx``
    package (the ``learn`` extra)."""
    import json

    from perception.tma import ONNX_FORMAT, feature_names

    if opset < 17:
        raise ValueError(f"opset must be >= 17 (LayerNormalization), got {opset}")
    path = Path(path)
    if path.suffix != ".onnx":
        raise ValueError(f"export path must end in .onnx, got {path}")
    path.parent.mkdir(parents=True, exist_ok=True)
    cfg = model.config
    model = model.eval()
    x = torch.zeros(1, cfg.tokens, cfg.n_features)
    m = torch.zeros(1, cfg.tokens)
    m[:, 0] = 1.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(model, (x, m), str(path), opset_version=opset, dynamo=False,
                          input_names=["features", "mask"], output_names=["position", "yaw_cs", "log_var"],
                          dynamic_axes={"features": {0: "n"}, "mask": {0: "n"}, "position": {0: "n"},
                                        "yaw_cs": {0: "n"}, "log_var": {0: "n"}})
    doc = {"format": ONNX_FORMAT, "opset": opset, "slots": cfg.slots, "views": list(cfg.views),
           "hypotheses": [[k, v] for k, v in cfg.hypotheses.items()], "features": feature_names(cfg.views, list(cfg.hypotheses)), "ego": cfg.ego,
           "config": cfg.to_dict(),
           "inputs": {"features": ["n", cfg.tokens, cfg.n_features], "mask": ["n", cfg.tokens]},
           "outputs": {"position": "offset [m] from the anchor, in the frame", "yaw_cs": "cos, sin of k(yaw - frame yaw)",
                       "log_var": "log variances of x, y, z [m^2] and of k·yaw [rad^2]"},
           "meta": meta or {}}
    path.with_name(path.name + ".json").write_text(json.dumps(doc, indent=2) + "\n")
    return path
