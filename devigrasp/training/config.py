"""What a training run is: ``TrainConfig`` (read from ``--config FILE``) and its sections."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

from learning.ppo_config import PPOConfig

from ..bench.spec import ESTIMATED_TEACHER_ESTIMATORS


KINDS = ("teacher", "student")
ESTIMATOR_LABELERS = ESTIMATED_TEACHER_ESTIMATORS
LABELERS = ("oracle", "teacher") + ESTIMATOR_LABELERS
"""Who labels a DAgger rollout's states: the classical ``oracle`` (true object pose), a trained
teacher (``teacher_checkpoint``), or a classical estimator's policy (``ESTIMATOR_LABELERS``,
pointer students only, whose ``model.estimator`` it must be: it is filled in when absent). The
last reads the same degraded views as the student, so its plan is made on the very estimate the
student's candidates sit at, and its grasp, jaw opening and retries are ones the student can
see the reason for."""



@dataclass(frozen=True)
class DaggerSection:
    iterations: int = 4
    episodes: int = 40
    """Episodes collected per iteration."""
    beta0: float = 1.0
    decay: float = 0.5
    epochs: int = 4
    """Passes over the aggregate after each iteration."""
    batch: int = 256
    """Steps (teacher) or whole episodes (student) per gradient step."""
    learning_rate: float = 1e-3
    max_dataset_steps: int | None = None
    """Cap on the aggregate (oldest episodes dropped); None keeps everything."""
    lift_lookahead: int = 0
    """The expert's lift labels name the waypoint this many past the one it moves toward
    (``ClassicalConfig.lift_label_lookahead``)."""


@dataclass(frozen=True)
class PPOSection(PPOConfig):
    """The ``ppo`` section of a config: ``learning.ppo_config.PPOConfig``'s hyper-parameters
    plus how long to fine-tune and the actor's initial log-std."""

    iterations: int = 0
    steps_per_worker: int = 128
    init_log_std: float = -1.6


@dataclass(frozen=True)
class TrainConfig:
    kind: str = "teacher"
    seed: int = 0
    terrain: str = "flat"
    objects: str = "seen"
    level: str = "none"
    """Degradation level of the rollouts (the teacher ignores the views: ``none``)."""
    max_steps: int = 150
    model: dict = field(default_factory=dict)
    """``learning.teacher.TeacherConfig`` or ``learning.student.StudentConfig`` fields."""
    dagger: DaggerSection = DaggerSection()
    ppo: PPOSection = PPOSection()
    labeler: str = "oracle"
    """``LABELERS``: ``oracle``, ``teacher`` (then ``teacher_checkpoint``) or, for a pointer
    student, its estimator's classical policy (``thm``, ``raw``, ...)."""
    teacher_checkpoint: str | None = None
    init_checkpoint: str | None = None
    """Start from this checkpoint's weights and model config (``model`` must then be empty),
    e.g. a shipped teacher to fine-tune with PPO alone (``dagger.iterations: 0``); a relative
    path is taken from the working directory, else from the repository's root."""
    pointer_init: str | None = None
    """Student: a pointer teacher checkpoint the pointer student's pointer part starts from
    (``learning.student.init_pointer_from_teacher``); ``model.pointer`` may then be ``{}`` (it
    becomes the teacher's config) or must match it. Resolved as ``init_checkpoint``."""
    seed_offset: int = 10_000_000
    """Training episode seeds start here (the bench draws its own)."""

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"unknown kind {self.kind!r}; valid: {', '.join(KINDS)}")
        if self.labeler not in LABELERS:
            raise ValueError(f"unknown labeler {self.labeler!r}; valid: {', '.join(LABELERS)}")
        if self.labeler == "teacher" and not self.teacher_checkpoint:
            raise ValueError("labeler 'teacher' needs teacher_checkpoint")
        if self.kind == "teacher" and self.labeler != "oracle":
            raise ValueError("the teacher is labelled by the oracle")
        if self.labeler in ESTIMATOR_LABELERS:
            if self.kind != "student" or not (self.model.get("pointer") is not None or self.pointer_init):
                raise ValueError(f"labeler {self.labeler!r} labels a pointer student (model.pointer) only")
            estimator = self.model.setdefault("estimator", self.labeler)
            if estimator != self.labeler:
                raise ValueError(f"labeler {self.labeler!r} labels on its own estimate, but model.estimator is "
                                 f"{estimator!r}: make them the same")
        if self.dagger.iterations < 0 or self.dagger.episodes < 1 or self.ppo.iterations < 0:
            raise ValueError("iterations must be >= 0 and episodes >= 1")
        if self.init_checkpoint and self.model:
            raise ValueError("give the model either as 'model' or as 'init_checkpoint' (whose config it "
                             "then is), not both")
        if self.pointer_init and (self.kind != "student" or self.init_checkpoint):
            raise ValueError("pointer_init starts a new student's pointer part: it needs kind 'student' "
                             "and no init_checkpoint")
        if self.pointer_init and self.model.get("pointer") is None:
            raise ValueError("pointer_init needs model.pointer ({} takes the teacher's config)")
        if self.ppo.gate_temperature <= 0 or self.ppo.pointer_temperature <= 0:
            raise ValueError("ppo.gate_temperature and ppo.pointer_temperature must be > 0")

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        d = dict(d)
        known = {f for f in cls.__dataclass_fields__}
        unknown = sorted(set(d) - known - {"comment"})
        if unknown:
            raise ValueError(f"unknown config keys {unknown}; valid: {', '.join(sorted(known))}")
        d.pop("comment", None)
        if "dagger" in d:
            d["dagger"] = DaggerSection(**d["dagger"])
        if "ppo" in d:
            d["ppo"] = PPOSection(**d["ppo"])
        return cls(**d)

    def to_dict(self) -> dict:
        return asdict(self)


def resolve_checkpoint(path) -> Path:
    """A config's checkpoint path: as given if it exists (relative to the working directory),
    else relative to the repository's root (``assets/models/...`` from anywhere)."""
    from ..sim.paths import REPO_DIR

    p = Path(path).expanduser()
    if not p.exists() and not p.is_absolute() and (REPO_DIR / p).exists():
        p = REPO_DIR / p
    if not p.exists():
        raise ValueError(f"checkpoint {path} does not exist (nor under {REPO_DIR})")
    return p


def load_config(path, kind: str) -> TrainConfig:
    doc = json.loads(Path(path).read_text())
    doc.setdefault("kind", kind)
    cfg = TrainConfig.from_dict(doc)
    if cfg.kind != kind:
        raise ValueError(f"{path} configures a {cfg.kind!r}, not a {kind!r}")
    return cfg
