"""The trained checkpoints shipped in ``assets/models/`` and which one a learned policy runs."""

from __future__ import annotations

from pathlib import Path

from ..sim.paths import ASSETS_DIR

MODELS_DIR = ASSETS_DIR / "models"
"""Trained checkpoints shipped with the repository (``<policy>.pt`` + ``<policy>.json``, and
``README.md`` with the commands that made them and their measured figures)."""


def shipped_models() -> list[str]:
    """Names of the learned policies with a shipped checkpoint (``teacher``, ``student``…)."""
    return sorted(p.stem for p in MODELS_DIR.glob("*.pt")) if MODELS_DIR.is_dir() else []


def shipped_checkpoint(policy: str) -> Path | None:
    """The shipped checkpoint named ``policy`` (``assets/models/<policy>.pt``), or None."""
    path = MODELS_DIR / f"{policy}.pt"
    return path if path.is_file() else None


DEFAULT_CHECKPOINTS = {"teacher": "teacher_pointer_lift_ppo", "student": "student_pointer",
                       "student-ga-tma": "student_pointer", "student-tma": "student"}
"""The shipped checkpoint a learned policy runs without ``--checkpoint``, where it is not the
one named after the policy: the best measured of its kind (``assets/models/README.md`` has
the measurements). The names of the variants they hold (``student-ga-tma``,
``student-tma``) run them too."""


def default_checkpoint(policy: str) -> Path | None:
    """The checkpoint ``devigrasp bench --policy POLICY`` runs when none is given (the one
    ``DEFAULT_CHECKPOINTS`` names, else the one named after the policy), or None."""
    if policy.startswith("teacher-"):
        policy = "teacher"  # the teacher on an estimated pose runs the teacher's network
    return shipped_checkpoint(DEFAULT_CHECKPOINTS.get(policy, policy)) or shipped_checkpoint(policy)
