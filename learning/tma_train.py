"""Supervised training of the TMA fusion on recorded measurement sequences (``devigrasp train tma``).

Samples: every step of every recorded episode with at least one filled slot, built by
``perception.tma.SlotBuffer`` exactly as the ``tma`` estimator builds them at run time; the
label is the true object pose in the slot frame. Episodes are split train/validation by
episode (``val_fraction``, seeded). The feature statistics come from the training slots.

``OUT`` gets ``config.json`` (resolved), ``stats.json`` (feature and target statistics, sample
counts), ``log.csv`` (one row per epoch: losses, validation position error against the
recording estimator's and the newest measurement's), ``tma.pt`` + ``tma.json`` (the checkpoint,
``learning.checkpoint``), ``state.pt`` (model, optimizer, epoch, RNG: ``resume``) and, at the
end, ``tma.onnx`` + ``tma.onnx.json`` (``learning.tma_fusion.export_onnx``).
"""

from __future__ import annotations

import csv
import glob
import json
import math
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
import torch

from perception.object_model import symmetry_period
from perception.sequences import MeasurementSequences
from perception.tma import SlotBuffer, feature_names

from . import checkpoint as ckpt
from .tma_fusion import TmaFusionConfig, TmaFusionNet, export_onnx, tma_loss

__all__ = ["TmaTrainConfig", "build_samples", "feature_statistics", "train", "LOG_FIELDS"]

LOG_FIELDS = ("epoch", "time_s", "train_loss", "val_loss", "val_pos_mm", "val_yaw_deg", "val_est_pos_mm",
              "val_newest_pos_mm", "train_samples", "val_samples")


@dataclass
class TmaTrainConfig:
    """A TMA training run (JSON under ``configs/learning/``); ``data``: .npz paths or globs."""

    kind: str = "tma"
    data: list = field(default_factory=list)
    model: dict = field(default_factory=dict)
    epochs: int = 30
    batch_size: int = 256
    learning_rate: float = 1e-3
    weight_decay: float = 1e-4
    yaw_weight: float = 0.5
    val_fraction: float = 0.15
    seed: int = 0
    max_minutes: float = 25.0
    """Stop (and export) after this wall time [min], whatever ``epochs`` says."""
    threads: int = 1

    def __post_init__(self) -> None:
        if self.kind != "tma":
            raise ValueError(f"a TMA training config has kind 'tma', got {self.kind!r}")
        if self.epochs < 1 or self.batch_size < 1 or not 0.0 <= self.val_fraction < 1.0:
            raise ValueError("need epochs >= 1, batch_size >= 1 and 0 <= val_fraction < 1")
        TmaFusionConfig.from_dict(self.model)

    @classmethod
    def from_dict(cls, d: dict) -> "TmaTrainConfig":
        d = {k: v for k, v in d.items() if k != "comment"}
        known = {f.name for f in fields(cls)}
        bad = sorted(set(d) - known)
        if bad:
            raise ValueError(f"unknown TMA training config keys {bad}; valid: {sorted(known)}")
        return cls(**d)

    @classmethod
    def load(cls, path) -> "TmaTrainConfig":
        return cls.from_dict(json.loads(Path(path).read_text()))

    def data_files(self, root: Path | None = None) -> list[Path]:
        files = []
        for pattern in self.data:
            p = Path(pattern)
            if not p.is_absolute() and root is not None and not glob.glob(str(p)):
                p = root / p
            found = sorted(glob.glob(str(p)))
            if not found:
                raise ValueError(f"data {pattern!r} matches no file (record some with devigrasp record-measurements)")
            files += [Path(f) for f in found]
        if not files:
            raise ValueError("the config names no data (data: [paths or globs of .npz])")
        return files


def build_samples(seqs: MeasurementSequences, cfg: TmaFusionConfig, episodes=None) -> dict:
    """Network inputs and labels of every step with a filled slot, as numpy arrays:
    ``features`` (S, B, F), ``mask`` (S, B), ``target_position`` (S, 3) [m, slot frame],
    ``target_yaw_cs`` (S, 2), ``has_yaw`` (S,), and for the metrics ``est_error`` (S,) [m]
    (the recording estimator's horizontal error, NaN when invalid), ``episode`` (S,)."""
    if tuple(seqs.views) != tuple(cfg.views):
        raise ValueError(f"the data's views {seqs.views} differ from the model's {list(cfg.views)}")
    out = {k: [] for k in ("features", "mask", "target_position", "target_yaw_cs", "has_yaw", "est_error",
                           "episode")}
    for e in range(seqs.n_episodes) if episodes is None else episodes:
        ep = seqs.episode(e)
        period = symmetry_period(ep["symmetry"])
        buf = SlotBuffer(cfg.slots, cfg.views)
        for i in range(len(ep["step"])):
            step = int(ep["step"][i])
            ego = ep["arm_base_world"][i] if cfg.ego else None
            for v in range(len(cfg.views)):
                if ep["meas_valid"][i, v]:
                    buf.push(step, v, ep["meas_position"][i, v], float(ep["meas_yaw"][i, v]), ep["meas_cov"][i, v],
                             float(ep["meas_residual"][i, v]), float(ep["meas_coverage"][i, v]),
                             int(ep["meas_pixels"][i, v]), ego)
            if not len(buf):
                continue
            feat, mask, anchor, frame_yaw = buf.features(step, period, bool(ep["moving"][i]), ego)
            c, s = math.cos(frame_yaw), math.sin(frame_yaw)
            d = np.asarray(ep["object_position"][i], float) - anchor
            out["features"].append(feat)
            out["mask"].append(mask)
            out["target_position"].append([c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]])
            k = 2 * math.pi / period if period > 0 else 0.0
            a = k * (float(ep["object_yaw"][i]) - frame_yaw)
            out["target_yaw_cs"].append([math.cos(a), math.sin(a)])
            out["has_yaw"].append(float(period > 0))
            est = ep["est_position"][i]
            err = np.linalg.norm(est[:2] - ep["object_position"][i][:2]) if ep["est_valid"][i] else np.nan
            out["est_error"].append(err)
            out["episode"].append(e)
    F = len(SlotBuffer(cfg.slots, cfg.views).features(0, 0.0)[0][0])
    shapes = {"features": (0, cfg.slots, F), "mask": (0, cfg.slots), "target_position": (0, 3),
              "target_yaw_cs": (0, 2)}
    return {k: (np.asarray(v, dtype=np.float32) if v else np.zeros(shapes.get(k, (0,)), np.float32))
            for k, v in out.items()}


def feature_statistics(samples: dict) -> dict:
    """Mean and std of each feature over the filled slots (std 1 where a feature is constant),
    and the per-axis std of the target offsets [m]."""
    filled = samples["mask"] > 0.5
    x = samples["features"][filled]
    if not len(x):
        raise ValueError("no filled slot in the training data: nothing to learn from")
    mean, std = x.mean(axis=0), x.std(axis=0)
    std = np.where(std < 1e-3, 1.0, std)
    tstd = np.maximum(samples["target_position"].std(axis=0), 1e-3)
    return {"feat_mean": mean.tolist(), "feat_std": std.tolist(), "target_std": tstd.tolist()}


def _tensors(samples: dict):
    return tuple(torch.from_numpy(samples[k]) for k in ("features", "mask", "target_position", "target_yaw_cs",
                                                       "has_yaw"))


def _evaluate(model, samples: dict, batch: int, yaw_weight: float) -> dict:
    if not len(samples["mask"]):
        return {"val_loss": math.nan, "val_pos_mm": math.nan, "val_yaw_deg": math.nan}
    model.eval()
    feats, mask, tp, ty, hy = _tensors(samples)
    losses, pos_err, yaw_err, n = 0.0, [], [], len(mask)
    with torch.no_grad():
        for lo in range(0, n, batch):
            sl = slice(lo, lo + batch)
            p, cs, lv = model(feats[sl], mask[sl])
            loss, _ = tma_loss(p, cs, lv, tp[sl], ty[sl], hy[sl], yaw_weight)
            losses += float(loss) * len(p)
            pos_err.append((p[:, :2] - tp[sl][:, :2]).norm(dim=1))
            ang = torch.atan2(cs[:, 1], cs[:, 0]) - torch.atan2(ty[sl][:, 1], ty[sl][:, 0])
            ang = torch.remainder(ang + math.pi, 2 * math.pi) - math.pi
            yaw_err.append(ang.abs()[hy[sl] > 0.5])
    yaw = torch.cat(yaw_err)
    return {"val_loss": losses / n, "val_pos_mm": 1e3 * float(torch.cat(pos_err).mean()),
            "val_yaw_deg": math.degrees(float(yaw.mean())) if len(yaw) else math.nan}


def _split(seqs_list, val_fraction: float, seed: int):
    """Per file, the episode indices of the train and validation sets (by episode, seeded)."""
    rng = np.random.default_rng(seed)
    train, val = [], []
    for seqs in seqs_list:
        order = rng.permutation(seqs.n_episodes)
        n_val = int(round(val_fraction * seqs.n_episodes)) if seqs.n_episodes > 1 else 0
        val.append(sorted(order[:n_val].tolist()))
        train.append(sorted(order[n_val:].tolist()))
    return train, val


def _concat(parts: list[dict]) -> dict:
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def train(cfg: TmaTrainConfig, out, resume: bool = False, root: Path | None = None, command: str = "",
          progress=None) -> Path:
    """Run (or resume) ``cfg`` into folder ``out``; returns the exported ``tma.onnx``."""
    out = Path(out)
    state_path = out / "state.pt"
    if state_path.exists() and not resume:
        raise ValueError(f"{out} holds a run (state.pt); pass --resume to continue it or choose another --out")
    if resume and not state_path.exists():
        raise ValueError(f"--resume but {state_path} does not exist")
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(max(1, cfg.threads))
    torch.manual_seed(cfg.seed)
    mcfg = TmaFusionConfig.from_dict(cfg.model)
    files = cfg.data_files(root)
    seqs_list = [MeasurementSequences.load(f) for f in files]
    train_eps, val_eps = _split(seqs_list, cfg.val_fraction, cfg.seed)
    tr = _concat([build_samples(s, mcfg, e) for s, e in zip(seqs_list, train_eps)])
    va = _concat([build_samples(s, mcfg, e) for s, e in zip(seqs_list, val_eps)])
    if not len(tr["mask"]):
        raise ValueError(f"no training sample in {[str(f) for f in files]} (no step with a valid measurement)")
    model = TmaFusionNet(mcfg)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.learning_rate, weight_decay=cfg.weight_decay)
    start = 0
    if resume:
        state = torch.load(state_path, map_location="cpu", weights_only=True)
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        start = int(state["epoch"]) + 1
        torch.set_rng_state(state["rng"])
        stats = json.loads((out / "stats.json").read_text())
    else:
        stats = feature_statistics(tr)
        stats.update({"train_samples": len(tr["mask"]), "val_samples": len(va["mask"]),
                      "files": [str(f) for f in files], "features": feature_names(mcfg.views)})
        model.set_statistics(stats["feat_mean"], stats["feat_std"], stats["target_std"])
        (out / "config.json").write_text(json.dumps(asdict(cfg), indent=2) + "\n")
        (out / "stats.json").write_text(json.dumps(stats, indent=2) + "\n")
        with open(out / "log.csv", "w", newline="") as f:
            csv.DictWriter(f, LOG_FIELDS).writeheader()
    est_err = va["est_error"][np.isfinite(va["est_error"])]
    newest = np.linalg.norm(va["target_position"][:, :2], axis=1)  # the anchor is the newest measurement
    feats, mask, tp, ty, hy = _tensors(tr)
    n = len(mask)
    t0 = time.perf_counter()
    gen = torch.Generator().manual_seed(cfg.seed + start)
    for epoch in range(start, cfg.epochs):
        model.train()
        order = torch.randperm(n, generator=gen)
        total = 0.0
        for lo in range(0, n, cfg.batch_size):
            idx = order[lo:lo + cfg.batch_size]
            p, cs, lv = model(feats[idx], mask[idx])
            loss, _ = tma_loss(p, cs, lv, tp[idx], ty[idx], hy[idx], cfg.yaw_weight)
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()
            total += float(loss.detach()) * len(idx)
        row = {"epoch": epoch, "time_s": round(time.perf_counter() - t0, 2), "train_loss": total / n,
               **_evaluate(model, va, 1024, cfg.yaw_weight),
               "val_est_pos_mm": 1e3 * float(est_err.mean()) if len(est_err) else math.nan,
               "val_newest_pos_mm": 1e3 * float(newest.mean()) if len(newest) else math.nan,
               "train_samples": n, "val_samples": len(va["mask"])}
        with open(out / "log.csv", "a", newline="") as f:
            csv.DictWriter(f, LOG_FIELDS).writerow(row)
        torch.save({"model": model.state_dict(), "optimizer": opt.state_dict(), "epoch": epoch,
                    "rng": torch.get_rng_state()}, state_path)
        ckpt.save(out / "tma.pt", "tma", model, {"command": command, "epoch": epoch, **{
            k: row[k] for k in ("train_loss", "val_loss", "val_pos_mm", "val_yaw_deg")}})
        if progress is not None:
            progress(row)
        if time.perf_counter() - t0 > 60.0 * cfg.max_minutes:
            break
    return export_onnx(model, out / "tma.onnx", meta={"command": command, "stats": "stats.json"})
