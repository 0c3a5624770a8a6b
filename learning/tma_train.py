"""Supervised training of the TMA fusion on recorded measurement sequences (``devigrasp train tma``).

Samples: every step of every recorded episode with at least one filled slot, built by
``perception.tma.SlotBuffer`` exactly as the ``tma`` estimator builds them at run time; the
label is the true object pose in the slot frame. Episodes are split train/validation by
episode (``val_fraction``, seeded). The feature statistics come from the training slots.

``OUT`` gets ``config.json`` (resolved), ``stats.json`` (feature and target statistics, sample
counts), ``log.csv`` (one row per epoch: losses, validation position error against the
recording estimator's and the newest measurement's), ``tma.pt`` + ``tma.json`` (the checkpoint
of the epoch with the lowest validation median error, ``learning.checkpoint``), ``state.pt`` (model, optimizer, epoch, RNG: ``resume``) and, at the
end, ``curves.png``, ``eval.md`` + ``eval.json`` (the errors per motion × level and per views
seen, :func:`condition_table`, on ``eval_data`` or else the validation episodes) and ``tma.onnx`` + ``tma.onnx.json``
(``learning.tma_fusion.export_onnx``).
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
from perception.pose import PoseMeasurement
from perception.tma import Hypotheses, SlotBuffer, feature_names

from . import checkpoint as ckpt
from .tma_fusion import TmaFusionConfig, TmaFusionNet, export_onnx, tma_loss

__all__ = ["TmaTrainConfig", "build_samples", "condition_table", "feature_statistics", "plot_curves", "train",
           "LOG_FIELDS"]

LOG_FIELDS = ("epoch", "time_s", "train_loss", "val_loss", "val_pos_mm", "val_yaw_deg", "val_est_pos_mm",
              "val_newest_pos_mm", "val_pos_med_mm", "val_est_med_mm", "val_newest_med_mm", "train_samples",
              "val_samples")
"""``log.csv`` columns: the validation's horizontal position error [mm] as mean and median, of
the network, of the recording estimator and of the newest measurement alone."""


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
    smooth_weight: float = 0.0
    """Weight of the step-to-step term: the L1 error of the change of the world position from
    the step before, over the targets' scale (the policy re-plans when its estimate moves:
    an estimate right on average that jitters from step to step costs it re-plans)."""
    position_loss: str = "nll"
    """``"nll"``: the position by its Gaussian likelihood; ``"l1"``: by its L1 error (the
    median), the variances by the likelihood (``learning.tma_fusion.tma_loss``)."""
    eval_data: list = field(default_factory=list)
    """.npz paths or globs of recordings kept out of training: ``eval.md`` is computed on them
    (all their episodes) instead of on the validation episodes."""
    max_age: int = 24
    """Samples whose newest measurement is older than this [steps] are left out: past it the
    policy no longer acts on the estimate (``ClassicalConfig.occluded_max_age``), and what a
    target lost for seconds did cannot be learned from its measurements."""

    def __post_init__(self) -> None:
        if self.kind != "tma":
            raise ValueError(f"a TMA training config has kind 'tma', got {self.kind!r}")
        if self.position_loss not in ("nll", "l1"):
            raise ValueError(f"position_loss must be 'nll' or 'l1', got {self.position_loss!r}")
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

    def data_files(self, root: Path | None = None, patterns=None) -> list[Path]:
        files = []
        patterns = self.data if patterns is None else patterns
        for pattern in patterns:
            p = Path(pattern)
            if not p.is_absolute() and root is not None and not glob.glob(str(p)):
                p = root / p
            found = sorted(glob.glob(str(p)))
            if not found:
                raise ValueError(f"data {pattern!r} matches no file (record some with devigrasp record-measurements)")
            files += [Path(f) for f in found]
        if not files and patterns is self.data:
            raise ValueError("the config names no data (data: [paths or globs of .npz])")
        return files


def _measurement(ep: dict, i: int, v: int, view: str) -> PoseMeasurement | None:
    """View ``v``'s recorded measurement of step ``i`` (None where it gave none)."""
    if not ep["meas_valid"][i, v]:
        return None
    return PoseMeasurement(position=np.asarray(ep["meas_position"][i, v], float), yaw=float(ep["meas_yaw"][i, v]),
                           covariance=np.asarray(ep["meas_cov"][i, v], float),
                           residual=float(ep["meas_residual"][i, v]), coverage=float(ep["meas_coverage"][i, v]),
                           valid=True, n_pixels=int(ep["meas_pixels"][i, v]), view=view,
                           time=float(ep["time"][i]), symmetry=ep["symmetry"])


RESTING_TOLERANCE = 0.01
"""[m] an episode's samples end where the object's height leaves its first step's by more:
lifted in the jaws, tipped or fallen, it is no longer where a pose estimate should put it."""


def build_samples(seqs: MeasurementSequences, cfg: TmaFusionConfig, episodes=None, max_age: int | None = None) -> dict:
    """Network inputs and labels of every step with a filled slot while the object rests as
    placed (:data:`RESTING_TOLERANCE`) and, with ``max_age``, whose newest measurement is at
    most that many steps old, as numpy arrays:
    ``features`` (S, B, F), ``mask`` (S, B), ``target_position`` (S, 3) [m, slot frame],
    ``target_yaw_cs`` (S, 2), ``has_yaw`` (S,), and for the metrics ``est_error`` (S,) [m]
    (the recording estimator's horizontal error, NaN when invalid), ``episode`` (S,), the
    episode's ``level`` and ``motion`` and the views that measured the target this step
    (``seen``: ``"forward+wrist"``, ``"wrist"``, ``"no view"``…) (S,) str; the frame of each
    sample (``anchor`` (S, 3) [m], ``frame_yaw`` (S,)) and ``prev`` (S,), the index of the same
    episode's sample of the step before (-1: none)."""
    if tuple(seqs.views) != tuple(cfg.views):
        raise ValueError(f"the data's views {seqs.views} differ from the model's {list(cfg.views)}")
    out = {k: [] for k in ("features", "mask", "target_position", "target_yaw_cs", "has_yaw", "est_error",
                           "episode", "level", "motion", "seen", "anchor", "frame_yaw", "prev")}
    for e in range(seqs.n_episodes) if episodes is None else episodes:
        ep = seqs.episode(e)
        period = symmetry_period(ep["symmetry"])
        buf = SlotBuffer(cfg.slots, cfg.views, list(cfg.hypotheses))
        hyp = Hypotheses(cfg.hypotheses)
        z0 = float(ep["object_position"][0][2]) if len(ep["step"]) else 0.0
        last = None  # (step, sample index) of this episode's previous sample
        for i in range(len(ep["step"])):
            step = int(ep["step"][i])
            ego = ep["arm_base_world"][i] if cfg.ego else None
            measured = [_measurement(ep, i, v, cfg.views[v]) for v in range(len(cfg.views))]
            # the hypotheses run on every step, as at run time, whether or not it is a sample
            estimates = hyp.update(measured, float(ep["time"][i]), bool(ep["moving"][i])) if hyp.names else []
            for v, m in enumerate(measured):
                if m is not None:
                    buf.push(step, v, m.position, m.yaw, m.covariance, m.residual, m.coverage, m.n_pixels, ego)
            if not len(buf):
                continue
            if abs(float(ep["object_position"][i][2]) - z0) > RESTING_TOLERANCE:
                break  # lifted, tipped or fallen: no longer the resting pose a fusion estimates
            if max_age is not None and step - buf.newest_step() > max_age:
                continue
            feat, mask, anchor, frame_yaw = buf.features(step, period, bool(ep["moving"][i]), ego, estimates)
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
            out["anchor"].append(anchor)
            out["frame_yaw"].append(frame_yaw)
            out["prev"].append(last[1] if last is not None and last[0] == step - 1 else -1)
            last = (step, len(out["prev"]) - 1)
            out["level"].append(ep["level"])
            out["motion"].append(ep["motion"])
            seen = [cfg.views[v] for v in range(len(cfg.views)) if ep["meas_valid"][i, v]]
            out["seen"].append("+".join(seen) or "no view")
    shapes = {"features": (0, cfg.tokens, cfg.n_features), "mask": (0, cfg.tokens), "target_position": (0, 3),
              "target_yaw_cs": (0, 2), "anchor": (0, 3)}
    labels = ("level", "motion", "seen")
    return {k: (np.asarray(v, dtype=str) if k in labels else np.asarray(v, dtype=np.int64) if k == "prev" else
                np.asarray(v, dtype=np.float32) if v else np.zeros(shapes.get(k, (0,)), np.float32))
            for k, v in out.items()}


def feature_statistics(samples: dict) -> dict:
    """Mean and std of each feature over the filled slots (std 1 where a feature is constant),
    and the per-axis scale of the target offsets [m] (1.4826 × median absolute deviation)."""
    filled = samples["mask"] > 0.5
    x = samples["features"][filled]
    if not len(x):
        raise ValueError("no filled slot in the training data: nothing to learn from")
    mean, std = x.mean(axis=0), x.std(axis=0)
    std = np.where(std < 1e-3, 1.0, std)
    # a robust scale (1.4826 MAD): a few far-off labels must not coarsen the offsets' resolution
    t = samples["target_position"]
    tstd = np.maximum(1.4826 * np.median(np.abs(t - np.median(t, axis=0)), axis=0), 1e-3)
    return {"feat_mean": mean.tolist(), "feat_std": std.tolist(), "target_std": tstd.tolist()}


def _tensors(samples: dict):
    return tuple(torch.from_numpy(samples[k]) for k in ("features", "mask", "target_position", "target_yaw_cs",
                                                       "has_yaw"))


def _predict(model, samples: dict, batch: int = 1024) -> np.ndarray:
    """The network's position offsets (S, 3) [m, sample frame] on every sample."""
    model.eval()
    feats, mask = (torch.from_numpy(samples[k]) for k in ("features", "mask"))
    out = []
    with torch.no_grad():
        for lo in range(0, len(mask), batch):
            out.append(model(feats[lo:lo + batch], mask[lo:lo + batch])[0])
    return torch.cat(out).numpy() if out else np.zeros((0, 3), np.float32)


def _step_error(offset: np.ndarray, samples: dict, valid: np.ndarray | None = None) -> np.ndarray:
    """[m] per sample, how far the estimate's move from the step before is from the truth's
    (NaN where the sample has no step before, or ``valid`` is False at either step)."""
    def world(o):
        return _world_xy(torch.from_numpy(np.asarray(o, np.float32)), torch.from_numpy(samples["anchor"]),
                         torch.from_numpy(samples["frame_yaw"])).numpy()

    w, t = world(offset), world(samples["target_position"])
    prev = samples["prev"]
    out = np.full(len(prev), np.nan)
    has = prev >= 0
    if valid is not None:
        has[has] = valid[has] & valid[prev[has]]
    out[has] = np.linalg.norm((w[has] - w[prev[has]]) - (t[has] - t[prev[has]]), axis=1)
    return out


def condition_table(model, samples: dict, estimator: str = "recording") -> list[dict]:
    """Median and 90th-percentile horizontal error [mm] of the network, of each hypothesis
    token's estimator (where it had an estimate; without hypotheses, the recording
    ``estimator``'s) and the median of the newest measurement's, per motion × level and per
    views seen: where the fusion wins and where it loses."""
    cfg = model.config
    offsets = _predict(model, samples)
    net = np.linalg.norm(offsets[:, :2] - samples["target_position"][:, :2], axis=1)
    net_step = _step_error(offsets, samples)
    others, steps = {}, {}
    if cfg.hypotheses:
        for j, name in enumerate(cfg.hypotheses):
            tok = cfg.slots + j
            err = np.linalg.norm(samples["features"][:, tok, 0:2] - samples["target_position"][:, :2], axis=1)
            has = samples["mask"][:, tok] > 0.5
            others[name] = np.where(has, err, np.nan)
            steps[name] = _step_error(samples["features"][:, tok, 0:3], samples, has)
    else:
        others[estimator] = samples["est_error"]
    newest = np.linalg.norm(samples["target_position"][:, :2], axis=1)
    groups = [("all", "all", np.ones(len(net), bool))]
    for motion in sorted(set(samples["motion"])):
        for level in sorted(set(samples["level"])):
            groups.append((motion, level, (samples["motion"] == motion) & (samples["level"] == level)))
    for seen in sorted(set(samples["seen"])):
        groups.append(("views", seen, samples["seen"] == seen))
    rows = []
    for a, b, sel in groups:
        if not sel.any():
            continue
        row = {"group": a, "value": b, "samples": int(sel.sum()),
               "tma_med_mm": 1e3 * float(np.median(net[sel])), "tma_p90_mm": 1e3 * float(np.percentile(net[sel], 90))}
        for name, err in others.items():
            e = err[sel][np.isfinite(err[sel])]
            row[f"{name}_med_mm"] = 1e3 * float(np.median(e)) if len(e) else math.nan
            row[f"{name}_p90_mm"] = 1e3 * float(np.percentile(e, 90)) if len(e) else math.nan
        row["newest_med_mm"] = 1e3 * float(np.median(newest[sel]))
        for name, err in [("tma", net_step), *steps.items()]:
            e = err[sel][np.isfinite(err[sel])]
            row[f"{name}_step_mm"] = 1e3 * float(np.median(e)) if len(e) else math.nan
        rows.append(row)
    return rows


def write_condition_table(rows: list[dict], path: Path, where: str = "the validation episodes") -> Path:
    """``rows`` of :func:`condition_table` as a Markdown table."""
    names = [k[:-7] for k in rows[0] if k.endswith("_med_mm") and k not in ("tma_med_mm", "newest_med_mm")]
    stepped = [n for n in ["tma", *names] if f"{n}_step_mm" in rows[0]]
    head = "| motion / views | level | samples | tma median | tma p90 | " + " | ".join(
        f"{n} median | {n} p90" for n in names) + " | newest median | " + " | ".join(
        f"{n} step" for n in stepped) + " |"
    lines = [head, "|---|---|--:|" + "--:|" * (3 + 2 * len(names) + len(stepped))]
    for r in rows:
        cells = [f"{r['tma_med_mm']:.1f}", f"{r['tma_p90_mm']:.1f}"]
        cells += [f"{r[f'{n}_{q}_mm']:.1f}" for n in names for q in ("med", "p90")] + [f"{r['newest_med_mm']:.1f}"]
        cells += [f"{r[f'{n}_step_mm']:.1f}" for n in stepped]
        lines.append(f"| {r['group']} | {r['value']} | {r['samples']} | " + " | ".join(cells) + " |")
    path.write_text(f"Horizontal position error [mm] on {where}, steps whose newest measurement is at most "
                    "max_age steps old, the object resting as placed; *step*: the median error of the "
                    "estimate's move from the step before against the truth's (what makes the policy "
                    "re-plan).\n\n" + "\n".join(lines) + "\n")
    return path


def plot_curves(log_csv: Path, out_png: Path) -> Path | None:
    """Training curve: loss and the validation's median position error against the recording
    estimator's and the newest measurement's. None without matplotlib."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    with open(log_csv, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return None
    ep = [int(r["epoch"]) for r in rows]
    col = lambda k: [float(r[k]) if r.get(k) not in (None, "") else math.nan for r in rows]  # noqa: E731
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.6))
    a.plot(ep, col("train_loss"), label="train")
    a.plot(ep, col("val_loss"), label="validation")
    a.set_xlabel("epoch"), a.set_ylabel("NLL"), a.legend(), a.set_title("loss")
    b.plot(ep, col("val_pos_med_mm"), label="tma")
    b.plot(ep, col("val_est_med_mm"), "--", label="recording estimator")
    b.plot(ep, col("val_newest_med_mm"), ":", label="newest measurement")
    b.set_xlabel("epoch"), b.set_ylabel("median horizontal error [mm]"), b.legend(), b.set_title("validation")
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png


def _world_xy(offset, anchor, frame_yaw):
    c, s = torch.cos(frame_yaw), torch.sin(frame_yaw)
    return torch.stack([anchor[:, 0] + c * offset[:, 0] - s * offset[:, 1],
                        anchor[:, 1] + s * offset[:, 0] + c * offset[:, 1]], dim=1)


def _smooth_loss(model, t: dict, idx, position):
    """Mean L1 error, over the targets' scale, of the predicted world position's change from
    the step before against the truth's, on the samples of ``idx`` that have one."""
    prev = t["prev"][idx]
    has = prev >= 0
    if not bool(has.any()):
        return position.sum() * 0.0
    cur, before = idx[has], prev[has]
    p_before, _, _ = model(t["features"][before], t["mask"][before])
    move = (_world_xy(position[has], t["anchor"][cur], t["frame_yaw"][cur])
            - _world_xy(p_before, t["anchor"][before], t["frame_yaw"][before]))
    truth = (_world_xy(t["target_position"][cur], t["anchor"][cur], t["frame_yaw"][cur])
             - _world_xy(t["target_position"][before], t["anchor"][before], t["frame_yaw"][before]))
    return ((move - truth).abs() / model.target_std[:2]).sum(dim=1).mean()


def _evaluate(model, samples: dict, batch: int, yaw_weight: float) -> dict:
    if not len(samples["mask"]):
        return {"val_loss": math.nan, "val_pos_mm": math.nan, "val_yaw_deg": math.nan, "val_pos_med_mm": math.nan}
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
    pos_err = torch.cat(pos_err)
    return {"val_loss": losses / n, "val_pos_mm": 1e3 * float(pos_err.mean()),
            "val_pos_med_mm": 1e3 * float(pos_err.median()),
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
    offset, prev = 0, []
    for p in parts:  # the previous-sample indices point into their own part
        prev.append(np.where(p["prev"] >= 0, p["prev"] + offset, -1))
        offset += len(p["prev"])
    out = {k: np.concatenate([p[k] for p in parts]) for k in parts[0] if k != "prev"}
    out["prev"] = np.concatenate(prev).astype(np.int64)
    return out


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
    tr = _concat([build_samples(s, mcfg, e, cfg.max_age) for s, e in zip(seqs_list, train_eps)])
    va = _concat([build_samples(s, mcfg, e, cfg.max_age) for s, e in zip(seqs_list, val_eps)])
    if not len(tr["mask"]):
        raise ValueError(f"no training sample in {[str(f) for f in files]} (no step with a valid measurement)")
    model = TmaFusionNet(mcfg)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.learning_rate, weight_decay=cfg.weight_decay)
    start, best = 0, math.inf
    if resume:
        state = torch.load(state_path, map_location="cpu", weights_only=True)
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        start = int(state["epoch"]) + 1
        torch.set_rng_state(state["rng"])
        best = float(state.get("best", math.inf))
        stats = json.loads((out / "stats.json").read_text())
    else:
        stats = feature_statistics(tr)
        stats.update({"train_samples": len(tr["mask"]), "val_samples": len(va["mask"]),
                      "files": [str(f) for f in files],
                      "features": feature_names(mcfg.views, list(mcfg.hypotheses))})
        model.set_statistics(stats["feat_mean"], stats["feat_std"], stats["target_std"])
        (out / "config.json").write_text(json.dumps(asdict(cfg), indent=2) + "\n")
        (out / "stats.json").write_text(json.dumps(stats, indent=2) + "\n")
        with open(out / "log.csv", "w", newline="") as f:
            csv.DictWriter(f, LOG_FIELDS).writeheader()
    est_err = va["est_error"][np.isfinite(va["est_error"])]
    newest = np.linalg.norm(va["target_position"][:, :2], axis=1)  # the anchor is the newest measurement
    feats, mask, tp, ty, hy = _tensors(tr)
    tr_t = {"features": feats, "mask": mask, "target_position": tp, "prev": torch.from_numpy(tr["prev"]),
            "anchor": torch.from_numpy(tr["anchor"]), "frame_yaw": torch.from_numpy(tr["frame_yaw"])}
    scale = model.target_std.clone() if cfg.position_loss == "l1" else None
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
            loss, _ = tma_loss(p, cs, lv, tp[idx], ty[idx], hy[idx], cfg.yaw_weight, scale)
            if cfg.smooth_weight > 0:
                loss = loss + cfg.smooth_weight * _smooth_loss(model, tr_t, idx, p)
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()
            total += float(loss.detach()) * len(idx)
        row = {"epoch": epoch, "time_s": round(time.perf_counter() - t0, 2), "train_loss": total / n,
               **_evaluate(model, va, 1024, cfg.yaw_weight),
               "val_est_pos_mm": 1e3 * float(est_err.mean()) if len(est_err) else math.nan,
               "val_newest_pos_mm": 1e3 * float(newest.mean()) if len(newest) else math.nan,
               "val_est_med_mm": 1e3 * float(np.median(est_err)) if len(est_err) else math.nan,
               "val_newest_med_mm": 1e3 * float(np.median(newest)) if len(newest) else math.nan,
               "train_samples": n, "val_samples": len(va["mask"])}
        with open(out / "log.csv", "a", newline="") as f:
            csv.DictWriter(f, LOG_FIELDS).writerow(row)
        # tma.pt keeps the epoch of the lowest validation median error (every epoch without one)
        score = row["val_pos_med_mm"] if math.isfinite(row["val_pos_med_mm"]) else -math.inf
        if score <= best:
            best = score
            ckpt.save(out / "tma.pt", "tma", model, {"command": command, "epoch": epoch, **{
                k: row[k] for k in ("train_loss", "val_loss", "val_pos_mm", "val_pos_med_mm", "val_yaw_deg")}})
        torch.save({"model": model.state_dict(), "optimizer": opt.state_dict(), "epoch": epoch,
                    "rng": torch.get_rng_state(), "best": best}, state_path)
        if progress is not None:
            progress(row)
        if time.perf_counter() - t0 > 60.0 * cfg.max_minutes:
            break
    plot_curves(out / "log.csv", out / "curves.png")
    model, _ = ckpt.load(out / "tma.pt", "tma")  # the best epoch
    held_out = cfg.data_files(root, cfg.eval_data) if cfg.eval_data else []
    ev = (_concat([build_samples(MeasurementSequences.load(f), mcfg, None, cfg.max_age) for f in held_out])
          if held_out else va)
    if len(ev["mask"]):
        rows = condition_table(model, ev, seqs_list[0].meta.get("estimator", "recording"))
        (out / "eval.json").write_text(json.dumps(rows, indent=2) + "\n")
        where = (f"the held-out recordings {', '.join(str(f) for f in held_out)}" if held_out
                 else "the validation episodes")
        write_condition_table(rows, out / "eval.md", where)
    return export_onnx(model, out / "tma.onnx", meta={"command": command, "stats": "stats.json"})
