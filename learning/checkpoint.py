"""Checkpoints: a ``state_dict`` (``NAME.pt``, loaded with ``torch.load(weights_only=True)``)
beside a JSON file (``NAME.json``) with the model kind, its config and how it was made.

The JSON is the source of truth for rebuilding the network; the ``.pt`` holds tensors only (no
pickled code), so a checkpoint from someone else cannot run code when it is loaded.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

KINDS = ("teacher", "student", "tma")


class CheckpointError(ValueError):
    """A checkpoint that is missing, malformed or of another kind."""


def paths(path) -> tuple[Path, Path]:
    """``(NAME.pt, NAME.json)`` for ``NAME.pt``, ``NAME.json``, ``NAME`` or a folder holding
    one ``*.pt``."""
    p = Path(path).expanduser()
    if p.is_dir():
        pts = sorted(p.glob("*.pt"))
        if len(pts) != 1:
            raise CheckpointError(f"{p} holds {len(pts)} .pt files; name one of them")
        p = pts[0]
    if p.suffix in (".pt", ".json"):
        p = p.with_suffix("")
    return p.with_suffix(".pt"), p.with_suffix(".json")


def build(kind: str, config: dict):
    if kind == "teacher":
        from .teacher import TeacherConfig, TeacherNet

        return TeacherNet(TeacherConfig.from_dict(config))
    if kind == "student":
        from .student import StudentConfig, StudentNet

        return StudentNet(StudentConfig.from_dict(config))
    if kind == "tma":
        from .tma_fusion import TmaFusionConfig, TmaFusionNet

        return TmaFusionNet(TmaFusionConfig.from_dict(config))
    raise CheckpointError(f"unknown model kind {kind!r}; valid: {', '.join(KINDS)}")


def save(path, kind: str, model: torch.nn.Module, meta: dict | None = None) -> Path:
    """Write ``NAME.pt`` and ``NAME.json``; returns the ``.pt`` path. ``meta``: anything
    JSON-able that says how the model was made (command, data, figures)."""
    if kind not in KINDS:
        raise CheckpointError(f"unknown model kind {kind!r}; valid: {', '.join(KINDS)}")
    pt, js = paths(path)
    pt.parent.mkdir(parents=True, exist_ok=True)
    torch.save(model.state_dict(), pt)
    doc = {"kind": kind, "config": model.config.to_dict(), "meta": meta or {},
           "format": "devigrasp-learning/v1"}
    js.write_text(json.dumps(doc, indent=2, sort_keys=True) + "\n")
    return pt


def load(path, kind: str | None = None, map_location="cpu"):
    """``(model in eval mode, json document)``."""
    pt, js = paths(path)
    if not pt.exists() or not js.exists():
        raise CheckpointError(f"checkpoint needs both {pt} and {js}")
    doc = json.loads(js.read_text())
    if kind is not None and doc.get("kind") != kind:
        raise CheckpointError(f"{js} holds a {doc.get('kind')!r}, not a {kind!r}")
    model = build(doc["kind"], doc["config"])
    state = torch.load(pt, map_location=map_location, weights_only=True)
    model.load_state_dict(state)
    model.eval()
    return model, doc
