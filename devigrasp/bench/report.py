"""``devigrasp report DIR``: summary, tables and plots of a results folder.

Writes, from ``DIR/episodes.jsonl``:

- ``summary.json``: a list of rows ``{policy, level, terrain, objects, episodes, SR, SR_lo,
  SR_hi, AES, ASTS, AS_L1, OSSR, pose_err_mm, yaw_err_deg, pose_err_approach_mm,
  table_in_robot}`` (DESIGN §8; SR, its 95 % Wilson interval ``SR_lo``–``SR_hi`` and OSSR in
  percent, ASTS ``null`` without a success, OSSR ``null`` for records older than
  ``one_shot``, the pose errors ``null`` without an estimator's episode; ``table_in_robot``: the
  moving episodes in which the table reached ``metrics.TABLE_IN_ROBOT_M`` into the robot, in
  percent, ``null`` for still tables and records older than ``extra.table_overlap_m``);
  ``summary.csv``: the same rows (empty fields for ``null``).
- ``table.md``: the paper's Table 2 layout (per policy, AES/ASTS/AS-L1/SR for each level),
  one per (terrain, object set); after each, where estimator policies ran, their pose error
  (per level: median committed pose error "mm / yaw°" and median approach error in mm); its
  complex-terrain layout (policy × terrain) for each level, of the policies run there on more
  than one terrain; its ablation layout for each level where two or more
  ``student``/``student-<variant>`` policies ran (rows in the paper's order, ``ABLATION_ROWS``).
  Best value per column in bold (AES, ASTS and AS-L1 among the cells with SR above 0); each
  SR followed by its interval, ``70.0 [52–83]``. A failure table (per cell: failed episodes,
  their reasons, links to the videos of the failures
  ``devigrasp bench --video failures[:N]`` filmed, ``bench.videos``). With ``paired=BASELINE``, a last section compares every other
  policy with ``BASELINE`` episode by episode (``metrics.paired``: shared episodes, SR of each,
  episodes won and lost, the sign test's p, speed where both succeed), per (level, terrain,
  object set).
- ``tables.tex`` (``latex=True``): the same tables in the paper's LaTeX layouts (``bench.latex``).
- PNGs: ``sr_vs_level.png``, ``as_l1_vs_level.png`` (a line per policy), ``per_object_sr.png``
  (bars per object and policy, the paper's unseen-object figure; the ``difficult`` level when
  it ran, else all levels pooled) and ``failure_reasons.png`` (counts per policy).

Plots use matplotlib's Agg canvas directly: no pyplot, no global backend change.
"""

from __future__ import annotations

import csv
import json
import os
import sys
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .metrics import CELL_FIELDS, POSE_METRICS, SUMMARY_FIELDS, TABLE_IN_ROBOT_M, aggregate, cell_errors, field_value, group, paired, summarize
from .spec import CLASSICAL_POLICIES, LEARNED_POLICIES, objects_label, valid_levels, valid_terrains
from .store import RUN_FILE, read_records
from .videos import failure_videos

ABLATION_ROWS = {
    "student-cnn": "plain (CNN + GRU)",
    "student-thm": "+ THM",
    "student-tma": "+ THM + TMA",
    "student-ga-cnn": "+ GA",
    "student-ga-thm": "+ GA + THM",
    "student-ga-tma": "+ GA + THM + TMA",
}
"""The ablation table's rows (the paper's Table 3), in its order: the student variant of each
``student-<variant>`` name (``learning.student``); ``ga`` is the pointer head's grasp attention.
Other student names (``student``: whatever its checkpoint holds) follow, named as run."""

_TERRAIN_NAMES = {"flat": "Flat", "rough": "Rough", "slope": "Slope", "stairs": "Stairs"}


def _orders(out: Path, records: Sequence[Mapping[str, Any]]) -> dict[str, list[str]]:
    policies: list[str] = []
    run = out / RUN_FILE
    if run.exists():
        for r in json.loads(run.read_text()).get("runs", []):
            policies += [p for p in r.get("config", {}).get("policies", []) if p not in policies]
    known = list(CLASSICAL_POLICIES + LEARNED_POLICIES)
    extra = sorted({r["policy"] for r in records} - set(policies),
                   key=lambda p: (known.index(p) if p in known else len(known), p))
    return {"policy": policies + extra, "level": list(valid_levels()), "terrain": list(valid_terrains())}


def _fmt(value: float | None, digits: int) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


METRICS = (("AES", 1, min), ("ASTS", 1, min), ("AS_L1", 3, min), ("SR", 1, max))
"""The paper's four columns per cell: key, decimals, and which of ``min``/``max`` is best."""
BEST_IN_BOLD = "Best per column in bold (AES, ASTS and AS-L1 among the cells with SR above 0)."
"""The tables' bold rule (``_cells``), as their headers and captions state it."""
_HEAD = {"AES": "AES ↓", "ASTS": "ASTS ↓", "AS_L1": "AS-L1 ↓", "SR": "SR (%) ↑"}


def _bold_best(cells: list[list[float | None]], metrics: Sequence[tuple[str, int, Any]],
               bold: Callable[[str], str] = lambda s: f"**{s}**",
               ranked: list[list[float | None]] | None = None) -> list[list[str]]:
    """Format a column-major block of values, best of each column in ``bold`` (all of a tie
    for best; none where the column holds one value only). ``ranked``, of the same shape,
    holds the values that compete for best (``None``: out of the running); ``cells`` by default."""
    out = [[_fmt(v, d) for v in col] for col, (_, d, _) in zip(cells, metrics)]
    for j, (shown, col, (_, d, best)) in enumerate(zip(cells, ranked or cells, metrics)):
        values = [v for v in col if v is not None]
        if values and len({_fmt(v, d) for v in shown if v is not None}) > 1:
            top = _fmt(best(values), d)
            out[j] = [bold(s) if s == top and v is not None else s for s, v in zip(out[j], col)]
    return out


def _interval(row: Mapping[str, Any] | None, dash: str = "–") -> str:
    """`` [lo–hi]``: a row's 95 % Wilson interval of SR in whole percent ('' without one)."""
    if not row or row.get("SR_lo") is None or row.get("SR_hi") is None:
        return ""
    return f" [{row['SR_lo']:.0f}{dash}{row['SR_hi']:.0f}]"


def _cells(rows: list[list[Mapping[str, Any] | None]], metrics: Sequence[tuple[str, int, Any]],
           bold: Callable[[str], str] = lambda s: f"**{s}**",
           interval: Callable[[Mapping[str, Any] | None], str] = _interval) -> list[list[str]]:
    """``_bold_best`` of the metrics of column-major summary rows (``None``: no such cell),
    each SR followed by its ``interval``; a cell with SR 0 is bold in no other column."""
    values = [[(r or {}).get(m) for r in col] for col, (m, _, _) in zip(rows, metrics)]
    # a cell that lifted nothing (a fall ends early, a stand-still moves smoothly) is no best of
    # the step or smoothness columns
    ranked = [[v if m == "SR" or not r or r.get("SR") is None or r["SR"] > 0 else None
               for v, r in zip(vcol, col)] for vcol, col, (m, _, _) in zip(values, rows, metrics)]
    out = _bold_best(values, metrics, bold, ranked)
    for j, (col, (m, _, _)) in enumerate(zip(rows, metrics)):
        if m == "SR":
            out[j] = [s + interval(r) if r and r.get("SR") is not None else s for s, r in zip(out[j], col)]
    return out


def _md_table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] + [":-:"] * (len(header) - 1)) + "|"]
    return lines + ["| " + " | ".join(r) + " |" for r in rows]


@dataclass(frozen=True)
class Block:
    """One of the paper's tables over summary rows, whatever it is rendered to.

    kind: ``"levels"`` (Table 2: a row per policy, a column group per level), ``"terrains"``
    (Table 4: a row per (policy, terrain) at one level) or ``"ablation"`` (Table 3: a row per
    student variant at one level). keys: the rows' labels, ``(policy,)`` or ``(policy,
    terrain)``. groups: the column groups (levels; one ``None`` group for the others).
    cells: ``cells[i][g]``, the summary row of row ``i`` in group ``g`` (``None``: not run).
    """

    kind: str
    level: str | None
    terrain: str | None
    objects: str
    keys: tuple[tuple[str, ...], ...]
    groups: tuple[str | None, ...]
    cells: tuple[tuple[Mapping[str, Any] | None, ...], ...]

    def columns(self) -> tuple[list[list[Mapping[str, Any] | None]], list[tuple[str, int, Any]]]:
        """Column-major cells and their metrics: each group's ``METRICS`` in turn."""
        cols = [[row[g] for row in self.cells] for g in range(len(self.groups)) for _ in METRICS]
        return cols, [m for _ in self.groups for m in METRICS]


def table_blocks(rows: Sequence[Mapping[str, Any]]) -> list[Block]:
    """The tables of some summary rows, in order: per (terrain, objects) the levels table;
    per (level, objects) the terrains table of the policies run there on two or more terrains; per (level, terrain,
    objects) where two or more ``student…`` policies ran the ablation table (rows in
    ``ABLATION_ROWS`` order). Moving-table rows are left out (``motion_section``)."""
    rows = [r for r in rows if r.get("motion", "static") == "static"]
    by = {(r["policy"], r["level"], r["terrain"], r["objects"]): r for r in rows}
    policies = list(dict.fromkeys(r["policy"] for r in rows))
    levels = list(dict.fromkeys(r["level"] for r in rows))
    groups = list(dict.fromkeys((r["terrain"], r["objects"]) for r in rows))
    blocks = []
    for terrain, objects in groups:
        lv = [lvl for lvl in levels if any((p, lvl, terrain, objects) in by for p in policies)]
        pols = [p for p in policies if any((p, lvl, terrain, objects) in by for lvl in lv)]
        blocks.append(Block("levels", None, terrain, objects, tuple((p,) for p in pols), tuple(lv),
                            tuple(tuple(by.get((p, lvl, terrain, objects)) for lvl in lv) for p in pols)))
    for level in levels:
        for objects in dict.fromkeys(o for _, o in groups):
            terrains = list(dict.fromkeys(k[2] for k in by if k[1] == level and k[3] == objects))
            if len(terrains) < 2:
                continue
            ran = [p for p in policies if sum((p, level, t, objects) in by for t in terrains) > 1]
            entries = [(p, t) for p in ran for t in terrains if (p, level, t, objects) in by]
            if not entries:
                continue
            blocks.append(Block("terrains", level, None, objects, tuple(entries), (None,),
                                tuple((by[(p, level, t, objects)],) for p, t in entries)))
    for level in levels:
        for terrain, objects in groups:
            pols = [p for p in policies if p.startswith("student") and (p, level, terrain, objects) in by]
            if len(pols) < 2:
                continue
            pols.sort(key=lambda p: list(ABLATION_ROWS).index(p) if p in ABLATION_ROWS else len(ABLATION_ROWS))
            blocks.append(Block("ablation", level, terrain, objects, tuple((p,) for p in pols), (None,),
                                tuple((by[(p, level, terrain, objects)],) for p in pols)))
    return blocks


def render_table(rows: Sequence[Mapping[str, Any]], errors: Mapping[tuple, int] | None = None) -> str:
    """``table.md`` from summary rows (see the module docstring for its sections)."""
    lines = ["# DeViGrasp-Bench results", "",
             "AES and ASTS in high-level steps, AS-L1 on normalized actions, SR in percent with its "
             "95 % Wilson interval [lo–hi]; pooled over seeds. " + BEST_IN_BOLD, ""]
    by = {(r["policy"], r["level"], r["terrain"], r["objects"]): r for r in rows
          if r.get("motion", "static") == "static"}  # the moving cells have a section of their own
    for b in table_blocks(rows):
        cols, metrics = b.columns()
        body = _cells(cols, metrics)
        table = [list(labels) + [body[j][i] for j in range(len(cols))] for i, labels in enumerate(_md_labels(b))]
        label = objects_label(b.objects)
        if b.kind == "levels":
            lines += [f"## Visual degradation — terrain {b.terrain}, objects {label}", ""]
            header = ["Policy"] + [f"{lvl.capitalize()} {_HEAD[m]}" for lvl in b.groups for m, _, _ in METRICS]
            counts = sorted({by[k]["episodes"] for k in by if k[2:] == (b.terrain, b.objects)})
            lines += _md_table(header, table)
            lines += ["", f"Episodes per cell: {', '.join(map(str, counts))}.", ""]
            lines += _pose_section(by, [k[0] for k in b.keys], list(b.groups), b.terrain, b.objects)
        elif b.kind == "terrains":
            lines += [f"## Terrains — level {b.level}, objects {label}", ""]
            lines += _md_table(["Policy", "Terrain"] + [_HEAD[m] for m, _, _ in METRICS], table) + [""]
        else:
            lines += [f"## Ablation — level {b.level}, terrain {b.terrain}, objects {label}", ""]
            lines += _md_table(["Setting"] + [_HEAD[m] for m, _, _ in METRICS], table) + [""]
    lines += motion_section(rows)
    if errors:
        lines += ["## Errored episodes", "",
                  "Counted as failures in SR, left out of AES and AS-L1 (see episodes.jsonl, `extra.message`).", ""]
        lines += [f"- {cell[0]} / {cell[1]} / {cell[2]} / {objects_label(cell[3])}"
                  + "".join(f" / {m}" for m in cell[4:] if m != "static") + f": {n}" for cell, n in errors.items()]
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def motion_section(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """The paper's Table 5 layout for moving-table cells, per (terrain, objects): a row per
    (policy, motion), per level SR with its interval, OSSR and ASTS; static rows of the same
    policies and levels come first, for reference. Nothing without a moving cell."""
    moving = [r for r in rows if r.get("motion", "static") != "static"]
    lines: list[str] = []
    for terrain, objects in dict.fromkeys((r["terrain"], r["objects"]) for r in moving):
        here = [r for r in rows if (r["terrain"], r["objects"]) == (terrain, objects)]
        pols = list(dict.fromkeys(r["policy"] for r in here if r.get("motion", "static") != "static"))
        levels = list(dict.fromkeys(r["level"] for r in here if r.get("motion", "static") != "static"))
        motions = list(dict.fromkeys(r.get("motion", "static") for r in here))
        motions.sort(key=lambda m: m != "static")
        by = {(r["policy"], r["level"], r.get("motion", "static")): r for r in here}
        # records that measured how deep the table reached into the robot add its column
        measured = any(r.get("table_in_robot") is not None for r in here)
        heads = ("SR ↑", "OSSR ↑", "ASTS ↓") + (("In table ↓",) if measured else ())
        header = ["Policy", "Motion"] + [f"{lvl.capitalize()} {h}" for lvl in levels for h in heads]
        body = []
        for p in pols:
            for m in motions:
                cells = [by.get((p, lvl, m)) for lvl in levels]
                if not any(cells):
                    continue
                row = [p, m]
                for c in cells:
                    if c is None:
                        row += ["–"] * len(heads)
                        continue
                    row += [_fmt(c.get("SR"), 1) + _interval(c), _fmt(c.get("OSSR"), 1), _fmt(c.get("ASTS"), 1)]
                    if measured:
                        row.append(_fmt(c.get("table_in_robot"), 1))
                body.append(row)
        lines += [f"## Moving targets — terrain {terrain}, objects {objects_label(objects)}", "",
                  "DQ-Bench motions (`dq1`: the table moves sideways at up to 0.15 m/s, `dq2`: 0.15–0.30 m/s; "
                  "half the episodes also turn). OSSR: episodes that succeed without the hand backing off "
                  "(DESIGN §6)." + (f" In table: episodes in which the moving table reached {100 * TABLE_IN_ROBOT_M:.0f} cm "
                                    "or deeper into the robot, in percent of those that measured it (near 0 where the "
                                    "table collides with the robot, `WorldConfig.table_collides`)." if measured else ""),
                  ""]
        lines += _md_table(header, body) + [""]
    return lines


def _md_labels(b: Block) -> list[tuple[str, ...]]:
    if b.kind == "terrains":
        return [(p, _TERRAIN_NAMES.get(t, t)) for p, t in b.keys]
    if b.kind == "ablation":
        return [(f"{ABLATION_ROWS[p]} ({p})" if p in ABLATION_ROWS else p,) for (p,) in b.keys]
    return list(b.keys)


def _pose_section(by: Mapping[tuple, Mapping[str, Any]], policies: Sequence[str], levels: Sequence[str],
                  terrain: str, objects: str) -> list[str]:
    """Pose errors of the policies that have any in (terrain, objects), per level; none
    without such a policy."""
    def cell(p, lvl):
        return by.get((p, lvl, terrain, objects), {})

    pols = [p for p in policies if any(cell(p, lvl).get(k) is not None for lvl in levels for k in POSE_METRICS)]
    if not pols:
        return []
    lv = [lvl for lvl in levels if any(cell(p, lvl).get(k) is not None for p in pols for k in POSE_METRICS)]
    lines = [f"### Pose error — terrain {terrain}, objects {objects_label(objects)}", "",
             "Medians over the episodes: the error of the object pose committed to at the first final "
             "advance (position mm / yaw degrees modulo the object's symmetry), over those that "
             "committed; the episode's mean position error of the estimate over the approach before "
             "it (mm). Policies without a pose estimate (oracle, learned) have no row.", ""]
    header = ["Policy"] + [h for lvl in lv for h in (f"{lvl.capitalize()} pose err mm / yaw° ↓",
                                                       f"{lvl.capitalize()} approach mm ↓")]
    body = []
    for p in pols:
        row = [p]
        for lvl in lv:
            c = cell(p, lvl)
            mm, deg = c.get("pose_err_mm"), c.get("yaw_err_deg")
            row.append("–" if mm is None and deg is None else f"{_fmt(mm, 1)} / {_fmt(deg, 1)}")
            row.append(_fmt(c.get("pose_err_approach_mm"), 1))
        body.append(row)
    return lines + _md_table(header, body) + [""]


def render_failures(records: Sequence[Mapping[str, Any]], rows: Sequence[Mapping[str, Any]],
                    videos: Mapping[str, Mapping[str, Any]] | None = None) -> str:
    """The failure table: per cell (in the order of the summary ``rows``) with a failed episode,
    how many failed and why, and links to the videos of its failures (``videos.failure_videos``:
    ``{key: {"video": path relative to the folder, "reproduced": bool}}``). An empty string
    without a failure."""
    videos = videos or {}
    cells = group(records, CELL_FIELDS)
    keys = [tuple(r[f] for f in CELL_FIELDS) for r in rows]
    shown = [i for i, f in enumerate(CELL_FIELDS) if i < 4 or len({k[i] for k in keys}) > 1]
    body = []
    for cell in keys:
        recs = cells.get(cell, [])
        failed = sorted((r for r in recs if not r["success"]), key=lambda r: (r["seed"], r["index"]))
        if not failed:
            continue
        reasons = Counter(r["failure_reason"] or "unknown" for r in failed)
        links = []
        for r in failed:
            v = videos.get(r["key"])
            if v:
                note = "" if v["reproduced"] else " (replay ended otherwise)"
                links.append(f"[s{r['seed']} e{r['index']}]({v['video']}){note}")
        body.append([objects_label(cell[i]) if CELL_FIELDS[i] == "objects" else str(cell[i]) for i in shown]
                    + [f"{len(failed)} / {len(recs)}", ", ".join(f"{k} {n}" for k, n in reasons.most_common())]
                    + ([", ".join(links) or "–"] if videos else []))
    if not body:
        return ""
    lines = ["## Failures", "", "Failed episodes per cell (errored ones included) and their `failure_reason`."]
    if videos:
        lines[-1] += (" Videos: the first failures of each cell, filmed by running the episode again from its "
                      "spec (`devigrasp bench … --video failures[:N]`).")
    header = [CELL_FIELDS[i].capitalize() for i in shown] + ["Failed", "Reasons"] + (["Videos"] if videos else [])
    return "\n".join(lines + [""] + _md_table(header, body)) + "\n"


_PHASE_ORDER = ("approach", "align", "pregrasp", "grasp", "close", "lift", "hold", "wait", "retreat")


def render_phases(records: Sequence[Mapping[str, Any]], policies: Sequence[str]) -> str:
    """Median steps per phase of each cell's episodes that recorded ``phase_steps`` (a phase an
    episode never entered counts 0); an empty string when none did."""
    import numpy as np

    cells: dict[tuple, list[Mapping[str, int]]] = {}
    for r in records:
        ph = r.get("phase_steps")
        if ph and not r.get("error"):
            cells.setdefault(tuple(field_value(r, f) for f in CELL_FIELDS), []).append(ph)
    if not cells:
        return ""
    seen = {k for phs in cells.values() for ph in phs for k in ph}
    names = [n for n in _PHASE_ORDER if n in seen] + sorted(seen - set(_PHASE_ORDER))
    rank = {p: i for i, p in enumerate(policies)}
    keys = sorted(cells, key=lambda k: (k[4] != "static", k[4], k[2], k[3], rank.get(k[0], len(rank)), k[1]))
    moving = any(k[4] != "static" for k in keys)
    lines = ["## Steps per phase", "",
             "Median over a cell's episodes of the high-level steps spent in each phase of the policy.", ""]
    rows = [[p, lvl, t, objects_label(o)] + ([m] if moving else [])
            + [_fmt(float(np.median([ph.get(n, 0) for ph in cells[(p, lvl, t, o, m)]])), 0) for n in names]
            for p, lvl, t, o, m in keys]
    header = ["Policy", "Level", "Terrain", "Objects"] + (["Motion"] if moving else []) + names
    return "\n".join(lines + _md_table(header, rows)) + "\n"


def render_paired(records: Sequence[Mapping[str, Any]], baseline: str, policies: Sequence[str]) -> str:
    """The paired section of ``table.md``: each of ``policies`` against ``baseline`` on the
    episodes both ran, per (level, terrain, objects, motion); a policy that shares no episode with
    ``baseline`` in a cell gets no row there. Raises ``ValueError`` naming the policies
    present where ``baseline`` ran nowhere."""
    present = list(dict.fromkeys(r["policy"] for r in records))
    if baseline not in present:
        raise ValueError(f"--paired {baseline}: no episode of that policy here; policies present: "
                         f"{', '.join(present)}")
    lines = []
    for cell, recs in group(records, CELL_FIELDS[1:]).items():
        rows = [paired(recs, p, baseline) for p in policies if p != baseline]
        rows = [r for r in rows if r["episodes"]]
        if not rows:
            continue
        level, terrain, objects, motion = cell
        where = f"terrain {terrain}, objects {objects_label(objects)}" + (f", motion {motion}" if motion != "static" else "")
        lines += [f"## Paired against {baseline} — level {level}, {where}",
                  "", "On the episodes both ran (the same seeds and indices meet the same draws). Won: the "
                  f"policy succeeds where {baseline} fails; lost: the reverse; p: exact two-sided sign test "
                  "of won against lost. Speed on the episodes both succeed in: median steps, and in how "
                  f"many the policy is faster / slower than {baseline}.", ""]
        lines += _md_table(
            ["Policy", "Episodes", "SR (%)", f"{baseline} SR (%)", "Won", "Lost", "p", "Both succeed",
             "Median steps", f"{baseline} median steps", "Faster / slower"],
            [[r["policy"], str(r["episodes"]), _fmt(r["SR"], 1) + _interval(dict(zip(("SR_lo", "SR_hi"), r["SR_ci"]))),
              _fmt(r["baseline_SR"], 1) + _interval(dict(zip(("SR_lo", "SR_hi"), r["baseline_SR_ci"]))), str(r["won"]),
              str(r["lost"]), f"{r['p']:.3f}" if r["p"] >= 0.001 else "< 0.001", str(r["both"]),
              _fmt(r["steps"], 1), _fmt(r["baseline_steps"], 1), f"{r['faster']} / {r['slower']}"] for r in rows])
        lines.append("")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------ plots


def _figure(width: float = 6.4, height: float = 4.0):
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: PLC0415
    from matplotlib.figure import Figure  # noqa: PLC0415

    fig = Figure(figsize=(width, height), dpi=110)
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot(1, 1, 1)


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path)
    return path


def _level_plot(rows, metric: str, ylabel: str, path: Path) -> Path:
    """A line per policy over the levels, in each (terrain, objects, motion) context that ran
    the most levels (Table 2's, in a suite: the terrain, unseen and motion cells have fewer)."""
    fig, ax = _figure()
    context = lambda r: (r["terrain"], r["objects"], r.get("motion", "static"))  # noqa: E731
    spans = {c: len({r["level"] for r in rows if context(r) == c}) for c in dict.fromkeys(map(context, rows))}
    chosen = [c for c, n in spans.items() if n == max(spans.values())]
    levels = list(dict.fromkeys(r["level"] for r in rows if context(r) in chosen))
    lines: dict[tuple, list] = {}
    for r in rows:
        if context(r) in chosen:
            lines.setdefault((r["policy"], *context(r)), []).append(r)
    for (policy, terrain, objects, motion), rs in lines.items():
        got = {r["level"]: r[metric] for r in rs if r[metric] is not None}
        xs = [i for i, lvl in enumerate(levels) if lvl in got]
        where = [terrain, objects_label(objects)] + ([motion] if motion != "static" else [])
        label = f"{policy} ({', '.join(where)})" if len(chosen) > 1 else policy
        ax.plot(xs, [got[levels[i]] for i in xs], marker="o", label=label)
    ax.set_xticks(range(len(levels)), levels)
    ax.set_xlabel("degradation level")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def _per_object_plot(records, policies: Sequence[str], path: Path) -> Path:
    levels = {r["level"] for r in records}
    chosen = [r for r in records if r["level"] == "difficult"] if "difficult" in levels else list(records)
    # terrain is not an object property: on flat ground when there is any
    flat = any(r["terrain"] == "flat" for r in chosen)
    if flat:
        chosen = [r for r in chosen if r["terrain"] == "flat"]
    # seen objects first, then the unseen split (the paper's unseen-object figure)
    order = {"seen": 0, "unseen": 1}
    objects = sorted({(order.get(r.get("split"), 2), r["category"], r["object"]) for r in chosen})
    names = [Path(o).stem if os.sep in o else o for _, _, o in objects]
    objects = [(c, o) for _, c, o in objects]
    pols = [p for p in policies if any(r["policy"] == p for r in chosen)]
    by = group(chosen, ("policy", "object"))
    fig, ax = _figure(max(6.4, 0.35 * len(objects) * max(1, len(pols)) ** 0.5 + 2), 4.2)
    width = 0.8 / max(1, len(pols))
    for j, p in enumerate(pols):
        sr = [aggregate(by.get((p, o), []))["SR"] or 0.0 for _, o in objects]
        ax.bar([i + (j - (len(pols) - 1) / 2) * width for i in range(len(objects))], sr, width,
               label=f"{p} ({aggregate([r for r in chosen if r['policy'] == p])['SR']:.1f}% overall)")
    ax.set_xticks(range(len(objects)), names, rotation=60, ha="right", fontsize=7)
    ax.set_ylabel("SR (%)")
    ax.set_ylim(0, 100)
    split_of = {r["object"]: r.get("split") for r in chosen}
    n_seen = sum(1 for _, o in objects if split_of.get(o) == "seen")
    if 0 < n_seen < len(objects):
        ax.axvline(n_seen - 0.5, color="0.4", linestyle="--", linewidth=1)
        ax.text(n_seen - 0.4, 97, "unseen →", fontsize=8, va="top", color="0.3")
    which = "level difficult" if "difficult" in levels else "all levels pooled"
    which += ", flat terrain" if flat else ""
    ax.set_title(f"Success rate per object ({which})", fontsize=10)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))  # outside: bars stay visible
    return _save(fig, path)


def _failure_plot(records, policies: Sequence[str], path: Path) -> Path:
    failed = [r for r in records if not r["success"]]
    reasons = sorted({r["failure_reason"] or "unknown" for r in failed})
    fig, ax = _figure(6.4, max(2.5, 0.45 * len(reasons) * max(1, len(policies)) ** 0.5 + 1.2))
    height = 0.8 / max(1, len(policies))
    for j, p in enumerate(policies):
        counts = [sum(1 for r in failed if r["policy"] == p and (r["failure_reason"] or "unknown") == why)
                  for why in reasons]
        ax.barh([i + (j - (len(policies) - 1) / 2) * height for i in range(len(reasons))], counts, height, label=p)
    ax.set_yticks(range(len(reasons)), reasons, fontsize=8)
    ax.set_xlabel("failed episodes")
    ax.set_title("Failure reasons" if reasons else "Failure reasons (no failures)", fontsize=10)
    if policies and reasons:
        ax.legend(fontsize=8)
    return _save(fig, path)


# ----------------------------------------------------------------------------------- report


def write_summary(out: Path, rows: Sequence[Mapping[str, Any]]) -> list[Path]:
    """``summary.json`` and ``summary.csv`` of summary rows."""
    js, cs = out / "summary.json", out / "summary.csv"
    js.write_text(json.dumps(list(rows), indent=2) + "\n")
    with open(cs, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=SUMMARY_FIELDS)
        w.writeheader()
        w.writerows({k: ("" if r.get(k) is None else r[k]) for k in SUMMARY_FIELDS} for r in rows)
    return [js, cs]


def write_report(out: str | os.PathLike, *, plots: bool = True, quiet: bool = False,
                 paired: str | None = None, latex: bool = False) -> list[Path]:
    """Write summary, table and (``plots``) PNGs of ``out/episodes.jsonl``; returns the paths.
    ``paired``: a baseline policy to compare the others with, episode by episode (``render_paired``).
    ``latex``: also ``tables.tex``, the tables in the paper's LaTeX layouts (``latex.render_latex``)."""
    out = Path(out)
    records = read_records(out)
    if not records:
        raise ValueError(f"{out}/episodes.jsonl holds no episodes yet")
    order = _orders(out, records)
    rows = summarize(records, order)
    text = render_table(rows, cell_errors(records))
    failures = render_failures(records, rows, failure_videos(out, records))
    if failures:
        text = text + "\n" + failures
    phases = render_phases(records, order["policy"])
    if phases:
        text = text + "\n" + phases
    if paired is not None:
        text = text + "\n" + render_paired(records, paired, order["policy"])
    paths = write_summary(out, rows)
    table = out / "table.md"
    table.write_text(text)
    paths.append(table)
    if latex:
        from .latex import render_latex  # noqa: PLC0415 - it imports this module

        (out / "tables.tex").write_text(render_latex(rows))
        paths.append(out / "tables.tex")
    if plots:
        policies = [p for p in order["policy"] if any(r["policy"] == p for r in rows)]
        paths += [_level_plot(rows, "SR", "SR (%)", out / "sr_vs_level.png"),
                  _level_plot(rows, "AS_L1", "AS-L1 (normalized actions)", out / "as_l1_vs_level.png"),
                  _per_object_plot(records, policies, out / "per_object_sr.png"),
                  _failure_plot(records, policies, out / "failure_reasons.png")]
    if not quiet:
        print(table.read_text())
        for p in paths:
            print(f"wrote {p}", file=sys.stderr)
    return paths
