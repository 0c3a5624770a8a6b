"""Replay one recorded benchmark episode step by step: ``devigrasp replay DIR KEY``.

An episode is a pure function of its record's spec (policy, checkpoint, level, terrain, object,
motion, episode seed, step limit), so running the spec again reproduces it on the same code and
packages. The replay prints what the bench records leave out: per step, the policy's phase, the
base command and the measured base motion, the object as seen from the arm base, the hand's
distance to it, and which robot links touch the table with what force; with ``--csv`` it
writes them as a table, with ``--plot`` as a PNG, and with ``--video`` the episode's MP4. It
ends by comparing its outcome with the record's.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
from pathlib import Path

import numpy as np

from .spec import DEFAULT_EPISODE_FN, EpisodeSpec, episode_fn_path
from .store import RUN_FILE, read_records

EPISODE_FNS = {
    DEFAULT_EPISODE_FN: False,
    "devigrasp.bench.episode:run_episode_lean_contact": True,
}
"""The episode functions a replay reproduces, and whether each one's world has lean contact."""

COLUMNS = ("step", "phase", "v_cmd", "omega_cmd", "v_base", "omega_base", "object_x", "object_y", "object_z",
           "hand_to_object", "holding", "table_contacts", "table_force_n", "log")


class TraceRecorder:
    """Collects one row per step (``COLUMNS``) through the episode loop's recorder hook."""

    def __init__(self):
        self.rows: list[dict] = []
        self._logged = 0

    def add(self, task, obs, policy=None) -> None:
        T_ab = obs.arm_base_world
        obj = (np.linalg.inv(T_ab) @ obs.object_pose_world)[:3, 3]
        hand = (T_ab @ obs.ee_pose_arm_base)[:3, 3]
        touching = task.world.table_contacts()
        cmd = task.controller.command
        log = list(getattr(policy, "log", []))
        new, self._logged = log[self._logged:], len(log)
        phase = getattr(policy, "phase", None)
        self.rows.append({
            "step": task.step_index,
            "phase": "" if phase is None else str(getattr(phase, "value", phase)),
            "v_cmd": round(float(cmd.v), 3), "omega_cmd": round(float(cmd.omega), 3),
            "v_base": round(float(obs.base_velocity[0]), 3), "omega_base": round(float(obs.base_velocity[1]), 3),
            "object_x": round(float(obj[0]), 3), "object_y": round(float(obj[1]), 3), "object_z": round(float(obj[2]), 3),
            "hand_to_object": round(float(np.linalg.norm(hand - obs.object_pose_world[:3, 3])), 3),
            "holding": bool(obs.gripper_holding),
            "table_contacts": " ".join(sorted(touching)),
            "table_force_n": round(float(sum(touching.values())), 1),
            "log": " | ".join(new),
        })


def find_record(out: str | Path, key: str) -> dict:
    """The record of ``key`` in the results folder ``out``; a ``ValueError`` that names keys it
    does hold when it is not there."""
    records = read_records(out)
    if not records:
        raise ValueError(f"{out} holds no episode records (episodes.jsonl)")
    for r in records:
        if r.get("key") == key:
            return r
    policy = key.split("|", 1)[0]
    near = [r["key"] for r in records if r.get("key", "").startswith(policy + "|")][:5] or [r["key"] for r in records[:5]]
    raise ValueError(f"no episode {key!r} in {out} ({len(records)} records); keys look like: " + ", ".join(near))


def lean_contact_of(out: str | Path) -> bool:
    """Whether the folder's episodes ran in a lean-contact world (its ``run.json``)."""
    path = Path(out) / RUN_FILE
    fn = DEFAULT_EPISODE_FN
    if path.exists():
        fn = episode_fn_path(json.loads(path.read_text()).get("fixed", {}).get("episode_fn", fn))
    if fn not in EPISODE_FNS:
        raise ValueError(f"{out} was run with the episode function {fn!r}; a replay reproduces only "
                         + ", ".join(EPISODE_FNS))
    return EPISODE_FNS[fn]


def replay(out: str | Path, key: str, video: str | Path | None = None):
    """Run the episode ``key`` of the results folder ``out`` again; (record, outcome, trace rows)."""
    from .episode import play_spec

    record = find_record(out, key)
    lean = lean_contact_of(out)
    fields = {f.name for f in dataclasses.fields(EpisodeSpec)} - {"video_path"}
    spec = EpisodeSpec(**{k: record[k] for k in fields if k in record},
                       video_path=None if video is None else str(video))
    trace = TraceRecorder()
    outcome = play_spec(spec, lean_contact=lean, trace=trace)
    return record, outcome, trace.rows


def compare(record: dict, outcome) -> str:
    """One line: whether the replay's outcome is the record's."""
    def said(success, steps, reason):
        return f"{'success' if success else reason} after {steps} steps"

    was = said(record["success"], record["steps"], record.get("failure_reason"))
    now = said(outcome.success, outcome.steps, outcome.failure_reason)
    if was == now:
        return f"replayed: {now}, as recorded"
    return (f"replayed: {now}; the record says {was} (the code, a package or the machine changed since "
            "it was run)")


def plot_trace(rows: list[dict], path: str | Path, title: str = "") -> Path:
    """A PNG of the trace: the phases over the steps, the base command against the measured
    motion, and the hand's distance to the object with the table's contact force."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: PLC0415
    from matplotlib.figure import Figure  # noqa: PLC0415

    fig = Figure(figsize=(8.0, 6.4), dpi=110)
    FigureCanvasAgg(fig)
    top, mid, low = fig.subplots(3, 1, sharex=True, gridspec_kw={"height_ratios": (1, 2, 2)})
    steps = [r["step"] for r in rows]
    phases = list(dict.fromkeys(r["phase"] for r in rows))
    colours = {p: f"C{i % 10}" for i, p in enumerate(phases)}
    start = 0
    for i in range(1, len(rows) + 1):
        if i == len(rows) or rows[i]["phase"] != rows[start]["phase"]:
            end = steps[i] if i < len(rows) else steps[-1] + 1
            top.axvspan(steps[start], end, color=colours[rows[start]["phase"]], alpha=0.6, lw=0)
            if end - steps[start] >= 4:
                top.text((steps[start] + end) / 2, 0.5, rows[start]["phase"], ha="center", va="center", fontsize=7)
            start = i
    top.set_yticks([])
    top.set_ylabel("phase")
    if title:
        top.set_title(title, fontsize=9)
    mid.plot(steps, [r["v_cmd"] for r in rows], "C0--", lw=1, label="v commanded [m/s]")
    mid.plot(steps, [r["v_base"] for r in rows], "C0", lw=1, label="v measured")
    mid.plot(steps, [r["omega_cmd"] for r in rows], "C1--", lw=1, label="ω commanded [rad/s]")
    mid.plot(steps, [r["omega_base"] for r in rows], "C1", lw=1, label="ω measured")
    mid.axhline(0.0, color="k", lw=0.5)
    mid.set_ylabel("base")
    mid.legend(fontsize=7, ncol=2)
    mid.grid(alpha=0.3)
    low.plot(steps, [r["hand_to_object"] for r in rows], "C2", label="hand to object [m]")
    low.set_ylabel("hand to object [m]")
    low.set_xlabel("step")
    low.grid(alpha=0.3)
    force = low.twinx()
    force.bar(steps, [r["table_force_n"] for r in rows], width=1.0, color="C3", alpha=0.5)
    force.set_ylabel("table contact force [N]", color="C3")
    fig.tight_layout()
    fig.savefig(path)
    return Path(path)


def _fmt(row: dict) -> str:
    contacts = f" table: {row['table_contacts']} {row['table_force_n']:.0f} N" if row["table_contacts"] else ""
    return (f"{row['step']:4d} {row['phase']:<9} cmd v {row['v_cmd']:+.2f} ω {row['omega_cmd']:+.2f}"
            f"  base v {row['v_base']:+.2f} ω {row['omega_base']:+.2f}"
            f"  object ({row['object_x']:+.2f}, {row['object_y']:+.2f}, {row['object_z']:+.2f})"
            f"  hand {row['hand_to_object']:.2f} m{'  holding' if row['holding'] else ''}{contacts}")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out", type=Path, help="a bench results folder (its episodes.jsonl and run.json)")
    parser.add_argument("key", help="the episode's key, as in its record, e.g. 'thm|none|flat|seen|7|0|dq1'")
    parser.add_argument("--csv", type=Path, default=None, help="write the per-step trace here")
    parser.add_argument("--video", type=Path, default=None, help="write the episode's MP4 here")
    parser.add_argument("--plot", type=Path, default=None,
                        help="write a PNG of the trace here: phases, base command and motion, table contact")
    parser.add_argument("--quiet", action="store_true", help="print only the policy's log and the outcome")


def main(args: argparse.Namespace) -> int:
    if args.csv is not None and args.csv.suffix.lower() != ".csv":
        raise ValueError(f"--csv takes a .csv path, got {args.csv}")
    if args.video is not None and args.video.suffix.lower() != ".mp4":
        raise ValueError(f"--video takes an .mp4 path, got {args.video}")
    if args.plot is not None and args.plot.suffix.lower() != ".png":
        raise ValueError(f"--plot takes a .png path, got {args.plot}")
    record, outcome, rows = replay(args.out, args.key, args.video)
    for row in rows:
        if not args.quiet:
            print(_fmt(row))
        for line in filter(None, row["log"].split(" | ")):
            print(f"     {line}")
    if args.csv is not None:
        args.csv.parent.mkdir(parents=True, exist_ok=True)
        with open(args.csv, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=COLUMNS)
            writer.writeheader()
            writer.writerows(rows)
        print(f"wrote {args.csv}")
    if args.video is not None:
        print(f"wrote {args.video}")
    if args.plot is not None:
        args.plot.parent.mkdir(parents=True, exist_ok=True)
        print(f"wrote {plot_trace(rows, args.plot, f'{args.key}: {compare(record, outcome)}')}")
    print(compare(record, outcome))
    return 0
