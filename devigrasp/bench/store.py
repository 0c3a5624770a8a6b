"""The results folder: ``episodes.jsonl`` written so that no finished episode is ever lost or
written twice, and ``run.json`` holding the settings that produced it.

- Each record is one JSON line, written with a single ``write`` and then flushed and
  ``fsync``-ed, so after a crash or ``SIGKILL`` at any moment the file holds every episode
  that finished, plus at most one torn last line (no newline). Opening the store for writing
  truncates that torn tail; reading ignores it.
- A key already in the file is never appended again; a reader that meets a duplicate
  (written by hand, say) keeps the first.
- An archived folder holds ``episodes.jsonl.gz`` alone; opening the store for writing unpacks
  it in place (as ``gunzip`` would), so a rerun resumes it.
- One writer at a time: ``ResultStore`` holds an exclusive ``flock`` on ``DIR/.lock`` (released
  by the kernel when its process dies, however it dies).
- ``run.json``: the settings episodes depend on beyond their key (episode function,
  ``max_steps``, checkpoints) are fixed for a folder; a run asking different ones is refused.
  The grid (policies, levels, …) may grow between runs; each run is listed under ``runs``.
"""

from __future__ import annotations

import json
import os
import sys
import time
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .spec import BenchConfigError, BenchError, episode_fn_path

EPISODES_FILE = "episodes.jsonl"
PACKED_FILE = EPISODES_FILE + ".gz"
RUN_FILE = "run.json"
LOCK_FILE = ".lock"


def _scan(data: bytes, source: Path) -> tuple[list[dict[str, Any]], int]:
    """Records of complete lines (first of each key) and the byte length of those lines."""
    end = data.rfind(b"\n") + 1  # everything after the last newline is a torn write
    records: list[dict[str, Any]] = []
    seen: set[str] = set()
    twice: list[tuple[int, str]] = []
    for n, line in enumerate(data[:end].splitlines(), 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            key = rec["key"]
        except (ValueError, KeyError, TypeError):
            warnings.warn(f"{source}:{n}: not an episode record, ignored", stacklevel=3)
            continue
        if key in seen:
            twice.append((n, key))
            continue
        seen.add(key)
        records.append(rec)
    if twice:  # one warning for all of them: a merged file can repeat hundreds
        n, key = twice[0]
        more = f" and {len(twice) - 1} more (lines up to {twice[-1][0]})" if len(twice) > 1 else ""
        warnings.warn(f"{source}:{n}: episode {key} is listed twice{more}; the first of each is kept",
                      stacklevel=3)
    return records, end


def read_records(out: str | os.PathLike) -> list[dict[str, Any]]:
    """The finished episodes in ``out/episodes.jsonl`` (a torn last line ignored), or in
    ``out/episodes.jsonl.gz`` where only that is (an archived results folder)."""
    path = Path(out) / EPISODES_FILE
    packed = Path(out) / PACKED_FILE
    if not path.exists() and packed.exists():
        import gzip

        return _scan(gzip.decompress(packed.read_bytes()), packed)[0]
    if not path.exists():
        raise FileNotFoundError(f"no {EPISODES_FILE} in {out}: run `devigrasp bench --out {out}` first")
    return _scan(path.read_bytes(), path)[0]


class ResultStore:
    """Append-only, crash-safe episode records of one results folder (see module docstring).

    Use as a context manager; ``records`` and ``keys`` are the finished episodes, ``append``
    adds one; ``torn_bytes`` is the size of the torn tail dropped on opening (0 if none).
    """

    def __init__(self, out: str | os.PathLike):
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.path = self.out / EPISODES_FILE
        self._lock = _acquire_lock(self.out / LOCK_FILE)
        try:
            packed = self.out / PACKED_FILE
            if not self.path.exists() and packed.exists():
                _unpack(packed, self.path)
            data = self.path.read_bytes() if self.path.exists() else b""
            records, end = _scan(data, self.path)
            self._file = open(self.path, "ab")  # noqa: SIM115 - closed in close()
            if end < len(data):
                self._file.truncate(end)
                self._sync()
            self.torn_bytes = len(data) - end
            self.keys: set[str] = {r["key"] for r in records}
            self.records: list[dict[str, Any]] = records
        except BaseException:
            self._lock.close()
            raise

    def append(self, record: Mapping[str, Any]) -> bool:
        """Write one record durably; ``False`` (nothing written) if its key is already there."""
        key = record["key"]
        if key in self.keys:
            return False
        line = json.dumps(record, allow_nan=False, separators=(",", ":")) + "\n"
        self._file.write(line.encode())
        self._sync()
        self.keys.add(key)
        self.records.append(dict(record))
        return True

    def _sync(self) -> None:
        self._file.flush()
        os.fsync(self._file.fileno())

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()
        self._lock.close()

    def __enter__(self) -> ResultStore:
        return self

    def __exit__(self, *exc) -> None:
        self.close()



def _unpack(packed: Path, path: Path) -> None:
    """Replace ``packed`` by its decompressed copy ``path``; a crash leaves one of the two whole."""
    import gzip  # noqa: PLC0415

    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(gzip.decompress(packed.read_bytes()))
    os.replace(tmp, path)
    packed.unlink()


def _acquire_lock(path: Path):
    handle = open(path, "a")  # noqa: SIM115 - the lock lives as long as the store
    if sys.platform != "win32":
        import fcntl  # noqa: PLC0415

        try:
            fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            raise BenchError(f"another `devigrasp bench` is writing to {path.parent}; wait for it or use "
                             "another --out") from None
    return handle


# ---------------------------------------------------------------------------------- run.json


def _canonical(key: str, value: Any) -> Any:
    """A fixed setting in the form run.json compares: a renamed episode function under its
    current path, a shipped checkpoint as ``assets/models/NAME`` wherever the checkout lies
    (so a results folder committed in one clone resumes in another); else as it is."""
    if key == "episode_fn":
        return episode_fn_path(value)
    if not key.startswith("checkpoint[") or not isinstance(value, str):
        return value
    from .checkpoints import MODELS_DIR  # noqa: PLC0415 - it imports the simulator's paths

    path = Path(value)
    shipped = MODELS_DIR / path.name
    if path.exists():
        is_shipped = path.resolve() == shipped.resolve()
    else:  # recorded in another checkout: known by its place in the tree
        is_shipped = path.parts[-3:-1] == ("assets", "models") and shipped.is_file()
    return f"assets/models/{path.name}" if is_shipped else value


def update_run_json(out: str | os.PathLike, fixed: Mapping[str, Any], grid: Mapping[str, Any] | None) -> dict[str, Any]:
    """Check ``fixed`` against the folder's ``run.json`` and record this run; returns the file's content.

    fixed: settings every episode of the folder must share (refused when they differ).
    grid: this run's episode grid and execution settings, appended under ``runs``; None checks
    only (a run with nothing left to do writes nothing).
    """
    path = Path(out) / RUN_FILE
    info: dict[str, Any] = json.loads(path.read_text()) if path.exists() else {"fixed": dict(fixed), "runs": []}
    old = {k: _canonical(k, v) for k, v in info.get("fixed", {}).items()}
    fixed = {k: _canonical(k, v) for k, v in fixed.items()}
    diff = {k: (old.get(k), v) for k, v in fixed.items() if k in old and old[k] != v}
    if diff:
        what = "; ".join(f"{k}: folder has {a!r}, this run asks {b!r}" for k, (a, b) in diff.items())
        raise BenchConfigError(f"{out} holds episodes made with other settings ({what}); use another --out")
    if grid is None:
        return info
    info["fixed"] = {**dict(fixed), **old}
    info["runs"].append({"started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), **dict(grid)})
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(info, indent=2) + "\n")
    os.replace(tmp, path)
    return info
