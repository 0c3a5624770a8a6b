"""The episode contract between the benchmark runner and the task: ``EpisodeSpec`` in,
``EpisodeResult`` out, and the valid names that key an episode.

An episode function has the signature ``run_episode(spec: EpisodeSpec) -> EpisodeResult``
and is named by an import path string (``"devigrasp.bench.episode:run_episode"``), so worker
processes and Ray tasks import it themselves. It must be deterministic in ``spec``: the same
spec gives the same result whichever worker runs it (wall times aside).

Seeding (documented here because tables depend on it):

- ``EpisodeSpec.episode_seed`` is the first 63 bits of
  ``sha256("devigrasp-bench/v1|{terrain}|{objects}|{seed}|{index}")``. Policy and level are
  left out on purpose: every policy and degradation level meets the same scenes (table
  height, object pose, robot start) for the same (terrain, objects, seed, index), a paired
  comparison with less variance between the rows of a table; so does the table's motion, which
  moves that same scene (the motion is drawn from its own child of the seed). Draw everything from it, e.g.
  ``np.random.default_rng(spec.episode_seed)`` or ``SeedSequence([spec.episode_seed, ...])``;
  reduce it modulo 2**32 where a library demands a 32-bit seed.
- The object of an episode is ``objects[perm[index % n]]``, where ``perm`` is a permutation
  of the object set's ``n`` objects drawn from ``sha256("devigrasp-bench/v1/objects|{objects}|{seed}")``.
  Every run of ``n`` consecutive indices meets each object once; the permutation changes
  with the seed, so with ``N`` not a multiple of ``n`` the extra episodes fall on different
  objects for different seeds. It is the same for every policy, level and terrain.
"""

from __future__ import annotations

import hashlib
import math
import os
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

DEFAULT_EPISODE_FN = "devigrasp.bench.episode:run_episode"
"""Import path of the real episode function (``module:function``)."""

RENAMED_EPISODE_FNS = {"devigrasp.task:run_episode": DEFAULT_EPISODE_FN}
"""Episode-function paths that older results folders record, and where that function is now."""


def episode_fn_path(path: str) -> str:
    """``path`` with a renamed episode function resolved to its current import path."""
    return RENAMED_EPISODE_FNS.get(path, path)

DEFAULT_MAX_STEPS = 150
"""Episode limit in high-level steps (DESIGN §3)."""

CLASSICAL_POLICIES = ("oracle", "raw", "ema", "kalman", "thm", "tma")
"""The classical grasp policy fed by each estimator (DESIGN §7); ``tma`` is the learned fusion
(``perception.tma``), which needs onnxruntime (the ``onnx`` extra) and the shipped model."""

LEARNED_POLICIES = ("teacher", "student")
"""Learned policies; ``student-<variant>`` and ``student-ga-<variant>`` name the student's
ablation variants (``cnn``, ``thm``, ``tma``; ``ga``: the pointer head's grasp attention, the
paper's Table 3 rows) and ``teacher-<estimator>`` (``raw``, ``ema``, ``kalman``, ``thm``) the
teacher on that classical estimator's object pose (``devigrasp.policies.estimated``). A pointer
student (``learning.student``, ``StudentConfig.pointer``) runs behind its own
``StudentConfig.estimator`` the same way."""

OBJECT_SETS = ("seen", "unseen")
OBJECT_SUFFIXES = (".urdf", ".obj", ".stl")
_FALLBACK_LEVELS = ("none", "easy", "medium", "difficult", "hard")
_VARIANT = re.compile(r"^student-[a-z0-9][a-z0-9_+.-]*$")
ESTIMATED_TEACHER_ESTIMATORS = tuple(p for p in CLASSICAL_POLICIES if p not in ("oracle", "tma"))
"""The estimators of ``teacher-<estimator>`` (``oracle``'s pose is the true one: ``teacher``)."""
_ESTIMATED = re.compile(r"^teacher-(%s)$" % "|".join(ESTIMATED_TEACHER_ESTIMATORS))
_SEED_TAG = "devigrasp-bench/v1"


class BenchError(Exception):
    """Root of the benchmark's errors."""


class BenchConfigError(BenchError, ValueError):
    """A bad benchmark setting. The message lists the valid choices."""


class EpisodeFunctionError(BenchError):
    """The episode function cannot be imported or is not callable."""


# ------------------------------------------------------------------------------- valid names


def split_levels(value: str) -> list[str]:
    """Level names from one string: split on commas, or on semicolons when a custom ``k=v,…``
    level is among them."""
    sep = ";" if "=" in value else ","
    return [v.strip() for v in value.split(sep) if v.strip()]


def valid_levels() -> tuple[str, ...]:
    """Degradation levels, from ``perception.LEVELS`` (the literal DESIGN §5 list if it fails)."""
    try:
        from perception import LEVELS  # noqa: PLC0415 - heavy and optional at import time
        return tuple(LEVELS)
    except Exception:  # noqa: BLE001 - the perception package may be mid-edit or absent
        return _FALLBACK_LEVELS


def valid_motions() -> tuple[str, ...]:
    """Table motions, from ``devigrasp.sim.motion.MOTIONS``."""
    from ..sim.motion import MOTIONS  # noqa: PLC0415

    return tuple(MOTIONS)


def valid_terrains() -> tuple[str, ...]:
    """Terrain names, from ``devigrasp.sim.terrain.TERRAINS``."""
    from ..sim.terrain import TERRAINS  # noqa: PLC0415

    return tuple(TERRAINS)


def is_learned(policy: str) -> bool:
    """``teacher``, ``teacher-<estimator>``, ``student``, ``student-<variant>`` and
    ``student-ga-<variant>`` load a checkpoint (which must hold that variant)."""
    return policy in LEARNED_POLICIES or bool(_VARIANT.match(policy)) or bool(_ESTIMATED.match(policy))


def tma_problem(model=None) -> str | None:
    """Why the ``tma`` row cannot run here on ``model`` (an ``.onnx``; None: the shipped one,
    ``assets/models/tma/tma.onnx``), or None when it can: onnxruntime or the model missing."""
    from perception.tma import DEFAULT_MODEL, INSTALL_HINT, TMA_AVAILABLE  # noqa: PLC0415

    if not TMA_AVAILABLE:
        return f"policy 'tma' runs its learned fusion on onnxruntime: {INSTALL_HINT}"
    path = DEFAULT_MODEL if model is None else Path(model)
    side = path.with_name(path.name + ".json")
    if path.suffix != ".onnx" or not (path.is_file() and side.is_file()):
        return (f"policy 'tma' needs a model at {path} (an .onnx with {side.name} beside it): train one with "
                "devigrasp train tma --config configs/learning/tma_cpu.json --out DIR and pass "
                "--checkpoint tma=DIR/tma.onnx")
    return None


def tma_ready() -> bool:
    """The ``tma`` row can run here (:func:`tma_problem` is None)."""
    return tma_problem() is None


def check_policy(policy: str) -> str:
    if policy in CLASSICAL_POLICIES or is_learned(policy):
        return policy
    raise BenchConfigError(
        f"unknown policy {policy!r}; valid policies: {', '.join(CLASSICAL_POLICIES + LEARNED_POLICIES)}, "
        f"teacher-<estimator> (estimator in {', '.join(ESTIMATED_TEACHER_ESTIMATORS)}), student-<variant> or "
        "student-ga-<variant> (variant in cnn, thm, tma; learned ones need --checkpoint)")


def check_choice(kind: str, value: str, valid: tuple[str, ...]) -> str:
    if value not in valid:
        raise BenchConfigError(f"unknown {kind} {value!r}; valid {kind}s: {', '.join(valid)}")
    return value


# ----------------------------------------------------------------------------------- objects


@dataclass(frozen=True)
class ObjectEntry:
    """One object of an object set: ``name`` is what ``EpisodeSpec.object`` carries (a
    library name, or an absolute file path for user files)."""

    name: str
    category: str
    split: str


def canonical_objects(objects: str | os.PathLike) -> str:
    """``seen``/``unseen`` as they are; a path made absolute (it is part of the episode key)."""
    text = os.fspath(objects)
    if text in OBJECT_SETS:
        return text
    path = Path(text).expanduser()
    if not path.exists():
        raise BenchConfigError(
            f"object set {text!r} is neither {' nor '.join(OBJECT_SETS)} nor an existing path; valid: "
            f"{', '.join(OBJECT_SETS)}, a {'/'.join(OBJECT_SUFFIXES)} file, or a directory of them")
    text = str(path.resolve())
    if "|" in text:
        raise BenchConfigError(f"object path {text!r} contains '|', which episode keys use as separator")
    return text


def objects_label(objects: str) -> str:
    """A short name of a canonical object set, for file names and tables."""
    return objects if objects in OBJECT_SETS else f"user-{Path(objects).stem}"


def object_entries(objects: str) -> tuple[ObjectEntry, ...]:
    """The objects of a canonical object set, in a stable order (library order, or sorted files)."""
    if objects in OBJECT_SETS:
        from ..sim.objects import object_library  # noqa: PLC0415

        return tuple(ObjectEntry(s.name, s.category, s.split) for s in object_library(objects))
    path = Path(objects)
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in OBJECT_SUFFIXES)
        if not files:
            raise BenchConfigError(f"object directory {path} holds no {'/'.join(OBJECT_SUFFIXES)} files")
    elif path.suffix.lower() in OBJECT_SUFFIXES:
        files = [path]
    else:
        raise BenchConfigError(f"unsupported object file {path}: expected one of {', '.join(OBJECT_SUFFIXES)} "
                               "or a directory of them")
    return tuple(ObjectEntry(str(p), "user", "user") for p in files)


def check_user_objects(entries: tuple[ObjectEntry, ...]) -> None:
    """Prepare user files with ``resolve_object`` so a bad mesh fails before any episode."""
    from ..sim.objects import ObjectError, resolve_object  # noqa: PLC0415

    for e in entries:
        if e.category == "user":
            try:
                resolve_object(e.name)
            except ObjectError as exc:
                raise BenchConfigError(str(exc)) from exc


def _hash63(text: str) -> int:
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "big") >> 1


def episode_seed(terrain: str, objects: str, seed: int, index: int) -> int:
    """The episode's seed, in [0, 2**63); see the module docstring for what it leaves out."""
    return _hash63(f"{_SEED_TAG}|{terrain}|{objects}|{seed}|{index}")


def object_order(n: int, objects: str, seed: int) -> np.ndarray:
    """The permutation of an object set's ``n`` objects that episode indices cycle through."""
    return np.random.default_rng(_hash63(f"{_SEED_TAG}/objects|{objects}|{seed}")).permutation(n)


# ----------------------------------------------------------------------------------- records


@dataclass(frozen=True)
class EpisodeSpec:
    """One benchmark episode, everything the episode function needs.

    policy, level, terrain: names as validated by the runner. objects: ``"seen"``,
    ``"unseen"`` or an absolute path (file or directory). object: this episode's object, a
    library name or an absolute file path (give it to ``resolve_object``). seed, index: the
    user's seed and the episode's index within its (policy, level, terrain, objects, seed)
    cell. episode_seed: derived from the key (module docstring). max_steps: the limit in
    high-level steps. checkpoint: the learned policy's checkpoint, else ``None``.
    video_path: write the episode's video there when set. motion: the table's motion
    (``static``, ``dq1``, ``dq2``: ``devigrasp.sim.motion``), drawn from the episode seed.
    """

    policy: str
    level: str
    terrain: str
    objects: str
    object: str
    seed: int
    index: int
    episode_seed: int
    max_steps: int = DEFAULT_MAX_STEPS
    checkpoint: str | None = None
    video_path: str | None = None
    motion: str = "static"

    @property
    def key(self) -> str:
        return episode_key(self.policy, self.level, self.terrain, self.objects, self.seed, self.index,
                           self.motion)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def episode_key(policy: str, level: str, terrain: str, objects: str, seed: int, index: int,
                motion: str = "static") -> str:
    """``policy|level|terrain|objects|seed|index``, then ``|motion`` for a moving table: the
    identity of an episode in a results folder."""
    key = f"{policy}|{level}|{terrain}|{objects}|{int(seed)}|{int(index)}"
    return key if motion == "static" else f"{key}|{motion}"


@dataclass
class EpisodeResult:
    """What an episode function returns.

    success: the DESIGN §4 success test held. steps: high-level steps taken (≤ max_steps).
    failure_reason: ``None`` on success, else a short snake_case word (``timeout``,
    ``fell``, ``object_fallen``, ``qp_failure`` …). as_l1: the episode's mean L1 change of
    consecutive normalized actions (``metrics.as_l1``); left ``None`` it is computed from
    ``actions`` when those are given. actions: (T, 9) normalized actions, optional and not
    stored in ``episodes.jsonl``. object, category, split: filled from the spec's object set
    when left ``None``. wall_time_s: the episode's own wall time [s] (the runner measures
    it when left ``None``). timings: optional per-part wall times [s], e.g.
    ``{"physics": 3.1, "perception": 0.4}``. extra: any other JSON-able per-episode data.
    pose_err_mm, yaw_err_deg, pose_err_approach_mm, commits: an estimator policy's pose error
    (``bench.pose.POSE_FIELDS``, DESIGN §6), ``None`` where not measured; stored as top-level
    keys of the episode's record. phase_steps: steps per phase of a policy that has phases
    (the classical policy's ``approach``, ``align``, ``pregrasp``…), ``None`` otherwise; a
    top-level key of the record too. one_shot: the episode succeeded without backing off
    (OSSR, DESIGN §6), ``None`` where not tracked.
    """

    success: bool
    steps: int
    failure_reason: str | None = None
    as_l1: float | None = None
    actions: np.ndarray | None = field(default=None, repr=False)
    object: str | None = None
    category: str | None = None
    split: str | None = None
    wall_time_s: float | None = None
    timings: dict[str, float] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)
    pose_err_mm: float | None = None
    yaw_err_deg: float | None = None
    pose_err_approach_mm: float | None = None
    commits: int | None = None
    phase_steps: dict[str, int] | None = None
    one_shot: bool | None = None

    def __post_init__(self) -> None:
        if self.as_l1 is None and self.actions is not None:
            from .metrics import as_l1  # noqa: PLC0415

            self.as_l1 = as_l1(self.actions)
        if self.as_l1 is not None and not math.isfinite(self.as_l1):
            raise ValueError(f"non-finite AS-L1 {self.as_l1}")
        if self.success and self.failure_reason is not None:
            raise ValueError(f"a successful episode has failure_reason {self.failure_reason!r}")
        if self.steps < 0:
            raise ValueError(f"negative step count {self.steps}")
        for name in ("pose_err_mm", "yaw_err_deg", "pose_err_approach_mm"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        if self.commits is not None and self.commits < 0:
            raise ValueError(f"negative commits {self.commits}")
        if self.one_shot and not self.success:
            raise ValueError("a failed episode cannot be one-shot")
        if self.phase_steps is not None:
            if any(not isinstance(v, (int, np.integer)) or v < 0 for v in self.phase_steps.values()):
                raise ValueError(f"phase_steps must count steps (ints >= 0), got {self.phase_steps}")
            if sum(self.phase_steps.values()) > self.steps:
                raise ValueError(f"phase_steps {self.phase_steps} count more than the {self.steps} steps")
