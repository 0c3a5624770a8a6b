"""Videos of failed episodes: ``devigrasp bench --video failures[:N]``.

An episode is deterministic in its ``EpisodeSpec``, so a failure is filmed by running its spec
again with ``video_path`` set, after the run: the first ``N`` failed episodes of each cell (by
seed, then index) that have no video yet get one, ``DIR/videos/<policy>_<level>_<terrain>_
<objects>_s<seed>_e<index>.mp4``. An episode filmed during the run (``--videos K``) counts
toward the ``N`` of its cell. Errored episodes (an exception, a dead worker) are not filmed.

Each replay appends a line to ``DIR/videos/replays.jsonl`` (``REPLAYS_FILE``): the episode's
key, its video (relative to ``DIR``) and whether the replay ended as the recorded episode
did (``reproduced``: same success, steps and failure reason); ``report`` links the videos from
its failure table. Rerunning a finished folder with ``--video failures:N`` films what is
missing and runs nothing else.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from .progress import cell_of
from .spec import BenchConfigError, EpisodeSpec, ObjectEntry, objects_label

DEFAULT_PER_CELL = 3
"""Failed episodes filmed per cell by ``--video failures`` without ``:N``."""

REPLAYS_FILE = Path("videos") / "replays.jsonl"
"""The replays of a results folder, relative to it."""


def parse_video(value: str) -> int:
    """``failures`` (``DEFAULT_PER_CELL``) or ``failures:N``: failed episodes to film per cell."""
    kind, sep, count = value.strip().partition(":")
    if kind == "failures":
        if not sep:
            return DEFAULT_PER_CELL
        if count.isdigit() and int(count) >= 1:
            return int(count)
    raise BenchConfigError(f"--video takes failures or failures:N with N ≥ 1 (failed episodes filmed per cell), "
                           f"got {value!r}")


def video_name(spec: EpisodeSpec) -> str:
    """The file name of an episode's video (the ``--videos K`` naming)."""
    motion = getattr(spec, "motion", "static")
    tag = "" if motion == "static" else f"_{motion}"
    return (f"{spec.policy}_{spec.level}_{spec.terrain}{tag}_{objects_label(spec.objects)}"
            f"_s{spec.seed}_e{spec.index:04d}.mp4")


def read_replays(out: str | os.PathLike) -> dict[str, dict[str, Any]]:
    """The folder's replays by episode key (the last of a key), ``{}`` without any."""
    path = Path(out) / REPLAYS_FILE
    if not path.exists():
        return {}
    got = {}
    for line in path.read_text().splitlines():
        try:
            entry = json.loads(line)
        except json.JSONDecodeError:  # a torn last line of an interrupted replay
            continue
        got[entry["key"]] = entry
    return got


def failure_videos(out: str | os.PathLike, records: Iterable[Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """The failed episodes of ``records`` with a video on disk: ``{key: {"video": path relative
    to out, "reproduced": bool}}`` (a video made during the run is reproduced by definition)."""
    out = Path(out).resolve()
    replays = read_replays(out)
    got = {}
    for r in records:
        if r["success"] or r.get("error"):
            continue
        own = r.get("video_path")
        if own and Path(own).is_file():
            got[r["key"]] = {"video": _relative(Path(own), out), "reproduced": True}
        elif r["key"] in replays and (out / replays[r["key"]]["video"]).is_file():
            got[r["key"]] = {"video": replays[r["key"]]["video"], "reproduced": bool(replays[r["key"]]["reproduced"])}
    return got


def _relative(path: Path, out: Path) -> str:
    try:
        return path.resolve().relative_to(out).as_posix()
    except ValueError:
        return str(path)


def failure_replays(plan: Sequence[tuple[EpisodeSpec, ObjectEntry]], records: Iterable[Mapping[str, Any]],
                    out: str | os.PathLike, per_cell: int) -> list[tuple[EpisodeSpec, ObjectEntry]]:
    """The planned episodes to run again with a video: per cell, the first ``per_cell`` failed
    ones (by seed, index) less those that have a video already."""
    out = Path(out)
    by_key = {r["key"]: r for r in records}
    filmed = failure_videos(out, by_key.values())
    cells: dict[tuple, list[tuple[EpisodeSpec, ObjectEntry]]] = {}
    for spec, entry in plan:
        r = by_key.get(spec.key)
        if r is not None and not r["success"] and not r.get("error"):
            cells.setdefault(cell_of(r), []).append((spec, entry))
    tasks = []
    for failed in cells.values():
        failed.sort(key=lambda t: (t[0].seed, t[0].index))
        chosen = failed[:per_cell]
        tasks += [(replace(spec, video_path=str(out.resolve() / "videos" / video_name(spec))), entry)
                  for spec, entry in chosen if spec.key not in filmed]
    return tasks


def replay_entry(original: Mapping[str, Any], replay: Mapping[str, Any], out: str | os.PathLike) -> dict[str, Any]:
    """The ``REPLAYS_FILE`` line of a replay of the recorded episode ``original``."""
    same = all(original.get(k) == replay.get(k) for k in ("success", "steps", "failure_reason"))
    return {"key": original["key"], "video": _relative(Path(replay["video_path"]), Path(out).resolve()),
            "reproduced": same and not replay.get("error"), "success": replay["success"], "steps": replay["steps"],
            "failure_reason": replay["failure_reason"]}


def append_replay(out: str | os.PathLike, entry: Mapping[str, Any]) -> None:
    """Append a line to ``REPLAYS_FILE``, durably (a torn last line left on a line of its own)."""
    path = Path(out) / REPLAYS_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    torn = path.exists() and path.stat().st_size and not path.read_bytes().endswith(b"\n")
    with open(path, "a") as f:
        f.write(("\n" if torn else "") + json.dumps(dict(entry)) + "\n")
        f.flush()
        os.fsync(f.fileno())
