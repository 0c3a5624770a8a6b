"""The bench's progress on stderr: episodes done, the run's SR and the running SR of the cells
in flight.

On a terminal it is a redrawn tqdm bar whose postfix names the cells last heard from
(``thm/difficult 12/30 SR 66.7``); elsewhere (a log file, CI, ``nohup``) a redrawn bar is a
stream of carriage returns, so it prints a plain line every ``every_n`` episodes or
``every_s`` seconds, whichever comes first, and one when the run ends.
"""

from __future__ import annotations

import sys
import time
from collections import Counter
from collections.abc import Callable, Iterable, Mapping
from typing import IO, Any

from .metrics import CELL_FIELDS, field_value
from .spec import objects_label

SHOWN_CELLS = 3
"""Cells named on a progress line: the ones whose episodes finished last."""

EVERY_S = 30.0
"""Seconds between two plain progress lines at most [s]."""

LINES_PER_RUN = 20
"""Plain lines a run prints at about even steps of episodes (more when it is slow: ``EVERY_S``)."""


def cell_of(record: Mapping[str, Any]) -> tuple:
    """A record's (or an ``EpisodeSpec.to_dict()``'s) cell: its ``metrics.CELL_FIELDS`` values
    (a field's default where a record written before the field lacks it)."""
    return tuple(field_value(record, f) for f in CELL_FIELDS)


def _clock(seconds: float) -> str:
    m, s = divmod(int(round(seconds)), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class Progress:
    """Progress of a bench run of ``total`` episodes.

    planned: the cell (``cell_of``) of every episode of the grid, finished or not. done:
    records already in the results folder, counted in their cells' SR. quiet: print nothing.
    stream: where to write (stderr); a plain line per ``every_n`` episodes (default: about
    ``LINES_PER_RUN`` in a run) or ``every_s`` seconds unless ``stream.isatty()``. clock:
    seconds, monotonic (tests pass a fake one). desc: the lines' first word.
    """

    def __init__(self, total: int, planned: Iterable[tuple], done: Iterable[Mapping[str, Any]] = (), *,
                 quiet: bool = False, stream: IO[str] | None = None, every_n: int | None = None,
                 every_s: float = EVERY_S, clock: Callable[[], float] = time.monotonic, desc: str = "bench"):
        self.total = total
        self.desc = desc
        self.stream = sys.stderr if stream is None else stream
        self.quiet = quiet or total == 0
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.every_n = every_n or max(1, round(total / LINES_PER_RUN))
        self.every_s = every_s
        self.clock = clock
        self.planned = Counter(planned)
        self.episodes: Counter = Counter()
        self.wins: Counter = Counter()
        for r in done:
            self._count(r)
        self.n = self.errors = 0
        self.recent: list[tuple] = []
        self._varying = [i for i in range(len(CELL_FIELDS)) if len({c[i] for c in self.planned}) > 1]
        self._t0 = self._last_t = clock()
        self._last_n = 0
        self._bar = None
        if self.tty and not self.quiet:
            from tqdm import tqdm  # noqa: PLC0415

            self._bar = tqdm(total=total, desc=desc, unit="ep", file=self.stream, dynamic_ncols=True,
                             smoothing=0.1)

    def _count(self, record: Mapping[str, Any]) -> tuple:
        cell = cell_of(record)
        self.episodes[cell] += 1
        self.wins[cell] += bool(record["success"])
        return cell

    def label(self, cell: tuple) -> str:
        """``policy/level``, then the other cell fields that differ between the planned cells."""
        shown = [0, 1] + [i for i in self._varying if i > 1]
        values = [objects_label(cell[i]) if CELL_FIELDS[i] == "objects" else str(cell[i]) for i in shown]
        return "/".join(values)

    def cells_text(self) -> str:
        """``thm/difficult 12/30 SR 66.7, …``: the cells whose episodes finished last, newest first."""
        parts = []
        for cell in self.recent:
            n = self.episodes[cell]
            parts.append(f"{self.label(cell)} {n}/{self.planned.get(cell, n)} SR {100 * self.wins[cell] / n:.1f}")
        return ", ".join(parts)

    def _status(self) -> str:
        """The SR of every finished episode of the grid (this run's and earlier runs'), this
        run's errors, and the cells last heard from."""
        n = sum(self.episodes.values())
        sr = f"SR {100 * sum(self.wins.values()) / n:.1f}%" if n else "SR –"
        errored = f", {self.errors} errored" if self.errors else ""
        return f"{sr}{errored} | {self.cells_text()}"

    def add(self, record: Mapping[str, Any]) -> None:
        """Count a finished episode's record and show it."""
        cell = self._count(record)
        self.n += 1
        self.errors += bool(record.get("error"))
        self.recent = [cell] + [c for c in self.recent if c != cell][: SHOWN_CELLS - 1]
        if self.quiet:
            return
        if self._bar is not None:
            self._bar.update(1)
            self._bar.set_postfix_str(self._status())
            return
        now = self.clock()
        if self.n - self._last_n >= self.every_n or now - self._last_t >= self.every_s or self.n == self.total:
            self._line(now)

    def _line(self, now: float) -> None:
        elapsed = now - self._t0
        rate = self.n / elapsed if elapsed > 0 else 0.0
        eta = f", ETA {_clock((self.total - self.n) / rate)}" if rate and self.n < self.total else ""
        print(f"{self.desc} {self.n}/{self.total} episodes ({100 * self.n / self.total:.0f}%) in {_clock(elapsed)}"
              f"{eta} | {self._status()}", file=self.stream, flush=True)
        self._last_n, self._last_t = self.n, now

    def close(self) -> None:
        """End the bar; on a non-terminal, print the last line if the last episode had none."""
        if self._bar is not None:
            self._bar.close()
        elif not self.quiet and self.n and self.n != self._last_n:
            self._line(self.clock())

