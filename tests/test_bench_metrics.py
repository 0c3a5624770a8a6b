"""DeViGrasp-Bench metrics (DESIGN §6) on hand-computed episodes."""

from __future__ import annotations

import numpy as np
import pytest

from devigrasp.bench import SUMMARY_FIELDS, EpisodeResult, aggregate, as_l1, summarize


def rec(success, steps, as_l1=0.5, error=False, policy="thm", level="easy", terrain="flat", objects="seen"):
    return {"policy": policy, "level": level, "terrain": terrain, "objects": objects, "success": success,
            "steps": steps, "as_l1": None if error else as_l1, "error": error}


def test_as_l1_by_hand():
    # |1-0| + |0-0| = 1, then |1-1| + |-1-0| = 1  ->  mean 1.0
    assert as_l1([[0.0, 0.0], [1.0, 0.0], [1.0, -1.0]]) == pytest.approx(1.0)
    # 9-D: one change of 0.1 on every axis (0.9), then none (0.0) -> 0.45
    a = np.zeros((3, 9))
    a[1:] = 0.1
    assert as_l1(a) == pytest.approx(0.45)
    assert as_l1([0.5, -0.5, 0.5]) == pytest.approx(1.0)  # 1-D: T scalar actions


def test_as_l1_is_zero_without_two_actions_and_refuses_bad_input():
    assert as_l1(np.zeros((0, 9))) == 0.0
    assert as_l1(np.ones((1, 9))) == 0.0
    with pytest.raises(ValueError, match="NaN"):
        as_l1([[0.0], [np.nan]])
    with pytest.raises(ValueError, match="shape"):
        as_l1(np.zeros((2, 2, 2)))


def test_aggregate_by_hand():
    records = [rec(True, 40, 0.2), rec(True, 60, 0.4), rec(False, 150, 0.6), rec(False, 0, error=True)]
    agg = aggregate(records)
    assert agg["episodes"] == 4 and agg["errors"] == 1
    assert agg["SR"] == pytest.approx(50.0)              # 2 of 4; the errored one is a failure
    assert agg["AES"] == pytest.approx((40 + 60 + 150) / 3)  # errored episode: length unknown
    assert agg["ASTS"] == pytest.approx(50.0)
    assert agg["AS_L1"] == pytest.approx(0.4)


@pytest.mark.parametrize("k, n, lo, hi", [
    (21, 30, 52.124, 83.335),   # 70 % of 30: the ±16 a reader should see
    (1, 10, 1.788, 40.415),     # Wilson's textbook example
    (0, 10, 0.0, 27.753),       # not empty at 0 successes
    (10, 10, 72.247, 100.0),
    (2, 4, 15.004, 84.996),     # symmetric about 50 %
])
def test_wilson_interval_known_values(k, n, lo, hi):
    from devigrasp.bench.metrics import wilson

    got = wilson(k, n)
    assert got == pytest.approx((lo, hi), abs=1e-3)
    assert got[0] <= 100 * k / n <= got[1]


def test_wilson_interval_matches_scipy_and_refuses_bad_counts():
    from scipy.stats import binomtest

    from devigrasp.bench.metrics import wilson

    for n in (1, 3, 30, 500):
        for k in sorted({0, 1, n // 3, n // 2, n - 1, n}):
            ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
            assert wilson(k, n) == pytest.approx((100 * ci.low, 100 * ci.high), abs=1e-9)
    assert wilson(0, 0) == (None, None)
    with pytest.raises(ValueError, match=r"in \[0, n=3\]"):
        wilson(4, 3)


def test_aggregate_and_summary_carry_the_sr_interval():
    agg = aggregate([rec(True, 40)] * 21 + [rec(False, 150)] * 8 + [rec(False, 0, error=True)])
    assert agg["SR"] == pytest.approx(70.0)
    assert (agg["SR_lo"], agg["SR_hi"]) == pytest.approx((52.124, 83.335), abs=1e-3)  # errored: a failure
    assert aggregate([])["SR_lo"] is None and aggregate([])["SR_hi"] is None
    row = summarize([rec(True, 40), rec(False, 150)])[0]
    keys = list(row)
    assert keys[keys.index("SR"):keys.index("SR") + 3] == ["SR", "SR_lo", "SR_hi"]
    assert (row["SR_lo"], row["SR_hi"]) == pytest.approx((9.453, 90.547), abs=1e-3)


def test_aggregate_without_success_or_episodes():
    agg = aggregate([rec(False, 150), rec(False, 90)])
    assert agg["SR"] == 0.0 and agg["ASTS"] is None and agg["AES"] == pytest.approx(120.0)
    assert aggregate([])["SR"] is None
    assert aggregate([rec(False, 0, error=True)])["AES"] is None


def test_summarize_rows_cells_and_order():
    records = [rec(True, 50, level="hard"), rec(False, 150, level="easy"), rec(True, 30, level="easy"),
               rec(True, 70, policy="raw", level="easy")]
    rows = summarize(records, {"policy": ["raw", "thm"], "level": ["easy", "hard"]})
    assert [tuple(r) for r in rows] == [SUMMARY_FIELDS] * 3
    assert [(r["policy"], r["level"]) for r in rows] == [("raw", "easy"), ("thm", "easy"), ("thm", "hard")]
    thm_easy = rows[1]
    assert thm_easy["episodes"] == 2 and thm_easy["SR"] == 50.0 and thm_easy["AES"] == 90.0
    assert thm_easy["ASTS"] == 30.0


def test_episode_result_computes_and_checks_as_l1():
    res = EpisodeResult(success=False, steps=3, failure_reason="fell", actions=np.array([[0.0], [1.0], [0.0]]))
    assert res.as_l1 == pytest.approx(1.0)
    with pytest.raises(ValueError, match="non-finite"):
        EpisodeResult(success=False, steps=3, failure_reason="nan", as_l1=float("nan"))
    with pytest.raises(ValueError, match="failure_reason"):
        EpisodeResult(success=True, steps=3, failure_reason="fell")


# ------------------------------------------------------------------------- paired comparison


def test_sign_test_by_hand():
    from devigrasp.bench.metrics import sign_test

    # 3 won, 7 lost: 2 * P(X <= 3), X ~ Bin(10, 1/2) = 2 * (1 + 10 + 45 + 120) / 1024
    assert sign_test(3, 7) == pytest.approx(2 * 176 / 1024)
    assert sign_test(7, 3) == sign_test(3, 7)
    assert sign_test(0, 5) == pytest.approx(2 / 32)
    assert sign_test(2, 2) == 1.0 and sign_test(0, 0) == 1.0  # capped at 1; nothing to test
    with pytest.raises(ValueError):
        sign_test(-1, 2)


def ep(policy, seed, index, success, steps, **extra):
    return {**rec(success, steps, policy=policy, level="difficult"), "seed": seed, "index": index,
            "object": f"obj{index}", "episode_seed": 1000 * seed + index, **extra}


def test_paired_counts_wins_losses_and_speed_on_shared_episodes():
    from devigrasp.bench.metrics import paired

    records = [
        ep("student", 0, 0, True, 90), ep("thm", 0, 0, True, 100),     # both succeed, student faster
        ep("student", 0, 1, True, 120), ep("thm", 0, 1, True, 110),    # both succeed, student slower
        ep("student", 0, 2, True, 95), ep("thm", 0, 2, False, 150),    # won
        ep("student", 0, 3, False, 150), ep("thm", 0, 3, True, 80),    # lost
        ep("student", 1, 0, False, 150, error=True), ep("thm", 1, 0, True, 70),  # an error is a failure: lost
        ep("thm", 1, 1, True, 60),                                     # student did not run it: left out
    ]
    r = paired(records, "student", "thm")
    assert (r["episodes"], r["won"], r["lost"], r["both"], r["faster"], r["slower"]) == (5, 1, 2, 2, 1, 1)
    assert r["SR"] == pytest.approx(60.0) and r["baseline_SR"] == pytest.approx(80.0)
    assert r["steps"] == pytest.approx(105.0) and r["baseline_steps"] == pytest.approx(105.0)
    assert r["p"] == pytest.approx(1.0)  # 1 against 2: 2 * (1 + 3) / 8 > 1
    assert paired(records, "student", "oracle")["episodes"] == 0
    with pytest.raises(ValueError, match="not of the same episodes"):
        paired(records + [ep("raw", 0, 0, True, 90, object="other")], "raw", "thm")


def test_report_paired_section(tmp_path):
    from devigrasp.bench.report import render_paired

    records = [ep("student", 0, i, i < 2, 100) for i in range(4)] + [ep("thm", 0, i, i > 0, 110) for i in range(4)]
    text = render_paired(records, "thm", ["student", "thm"])
    assert "## Paired against thm — level difficult, terrain flat, objects seen" in text
    assert "| student | 4 | 50.0 [15–85] | 75.0 [30–95] | 1 | 2 | 1.000 | 1 | 100.0 | 110.0 | 1 / 0 |" in text
    with pytest.raises(ValueError, match="policies present: student, thm"):
        render_paired(records, "oracle", ["student", "thm"])


def test_paired_and_phase_sections_keep_each_motion_apart():
    """A moving table's episodes are their own cells: the static section pairs the static
    episodes only, and the moving ones get a section and a phase row of their own."""
    from devigrasp.bench.report import render_paired, render_phases

    static = [ep("tma", 0, i, True, 100) for i in range(3)] + [ep("thm", 0, i, i == 0, 110) for i in range(3)]
    moving = [dict(ep("tma", 0, i, False, 150), motion="dq1") for i in range(2)]
    moving += [dict(ep("thm", 0, i, True, 120), motion="dq1") for i in range(2)]
    for r in static + moving:
        r["phase_steps"] = {"approach": 20 if r.get("motion", "static") == "static" else 60}
    text = render_paired(static + moving, "thm", ["tma", "thm"])
    static_part, moving_part = text.split("## Paired against thm — level difficult, terrain flat, objects seen, motion dq1")
    assert "| tma | 3 | 100.0 [44–100] | 33.3 [6–79] | 2 | 0 |" in static_part
    assert "| tma | 2 | 0.0 [0–66] | 100.0 [34–100] | 0 | 2 |" in moving_part
    rows = [ln.split("|")[1:7] for ln in render_phases(static + moving, ["tma", "thm"]).splitlines() if ln.startswith("| tma")]
    assert [[c.strip() for c in r] for r in rows] == [["tma", "difficult", "flat", "seen", "static", "20"],
                                                        ["tma", "difficult", "flat", "seen", "dq1", "60"]]


def test_table_in_robot_counts_the_moving_episodes_the_table_reached_into_by_hand():
    from devigrasp.bench.report import motion_section

    depths = [0.0, 0.05, 0.0999, 0.10, 0.38]
    moving = [dict(ep("thm", 0, i, i < 2, 120), motion="dq1", extra={"table_overlap_m": d})
              for i, d in enumerate(depths)]
    moving.append(dict(ep("thm", 0, 5, False, 150), motion="dq1"))  # older than the key: not counted
    assert aggregate(moving)["table_in_robot"] == pytest.approx(40.0)  # 2 of the 5 that measured it
    static = [ep("thm", 0, i, True, 100) for i in range(2)]
    assert aggregate(static)["table_in_robot"] is None
    rows = summarize(static + moving)
    text = "\n".join(motion_section(rows))
    assert "None In table ↓" not in text and "Difficult In table ↓" in text
    assert "| thm | dq1 | 33.3 [10–70] | – | 120.0 | 40.0 |" in text, text
    assert "| thm | static | 100.0 [34–100] | – | 100.0 | – |" in text, text
    # records that never measured it keep the table as it was
    old = "\n".join(motion_section(summarize([dict(r, extra={}) for r in moving])))
    assert "In table" not in old


# ------------------------------------------------------------------------------- pose error


def test_pose_error_medians_by_hand():
    pose = [(True, 4.0, 1.0, 10.0), (False, 8.0, 3.0, 20.0), (True, 30.0, 7.0, 12.0), (False, None, None, 40.0)]
    records = [{**rec(s, 60), "pose_err_mm": mm, "yaw_err_deg": deg, "pose_err_approach_mm": app, "commits": 1}
               for s, mm, deg, app in pose]
    records.append(rec(False, 150))                              # an old record: no pose keys at all
    records.append({**rec(False, 0, error=True), "pose_err_mm": 99.0})  # errored: left out
    agg = aggregate(records)
    assert agg["pose_err_mm"] == pytest.approx(8.0)              # median of 4, 8, 30
    assert agg["yaw_err_deg"] == pytest.approx(3.0)              # median of 1, 3, 7
    assert agg["pose_err_approach_mm"] == pytest.approx(16.0)    # median of 10, 20, 12, 40: (12 + 20) / 2
    rows = summarize(records + [rec(True, 50, policy="oracle")])
    assert [tuple(r) for r in rows] == [SUMMARY_FIELDS] * 2
    oracle = next(r for r in rows if r["policy"] == "oracle")
    assert oracle["pose_err_mm"] is None and oracle["yaw_err_deg"] is None and oracle["pose_err_approach_mm"] is None


def test_records_without_pose_fields_aggregate_to_null():
    agg = aggregate([rec(True, 40), rec(False, 150), {**rec(True, 50), "pose_err_mm": None}])
    assert agg["pose_err_mm"] is None and agg["yaw_err_deg"] is None and agg["pose_err_approach_mm"] is None
    assert agg["SR"] == pytest.approx(200 / 3)


def test_report_pose_columns(tmp_path):
    import csv
    import json

    from devigrasp.bench.report import render_table, write_summary

    base = {"terrain": "flat", "objects": "seen", "episodes": 10, "SR": 50.0, "AES": 90.0, "ASTS": 60.0, "AS_L1": 0.3}
    none = {"pose_err_mm": None, "yaw_err_deg": None, "pose_err_approach_mm": None}
    rows = [{**base, **none, "policy": "oracle", "level": "easy"},
            {**base, "policy": "thm", "level": "easy", "pose_err_mm": 12.34, "yaw_err_deg": 3.21,
             "pose_err_approach_mm": 25.0},
            {**base, **none, "policy": "thm", "level": "hard", "pose_err_approach_mm": 40.0}]
    table = render_table(rows)
    # Table 2 keeps its four columns per level; the pose errors follow in a section of their own
    assert "| Policy | Easy AES ↓ | Easy ASTS ↓ | Easy AS-L1 ↓ | Easy SR (%) ↑ | Hard AES ↓" in table
    section = table.split("### Pose error — terrain flat, objects seen")[1]
    assert ("| Policy | Easy pose err mm / yaw° ↓ | Easy approach mm ↓ | Hard pose err mm / yaw° ↓ "
            "| Hard approach mm ↓ |") in section
    assert "| thm | 12.3 / 3.2 | 25.0 | – | 40.0 |" in section
    assert "| oracle |" not in section                           # no estimate: no row
    assert "Pose error" not in render_table([rows[0]])           # no estimator: no section
    old = [{k: v for k, v in r.items() if k not in none} for r in rows]  # rows of an old summary
    assert "| thm |" in render_table(old) and "Pose error" not in render_table(old)
    write_summary(tmp_path, rows)
    with open(tmp_path / "summary.csv") as f:
        got = list(csv.DictReader(f))
    assert tuple(got[0]) == SUMMARY_FIELDS
    assert (got[0]["pose_err_mm"], got[1]["pose_err_mm"], got[1]["yaw_err_deg"]) == ("", "12.34", "3.21")
    assert json.loads((tmp_path / "summary.json").read_text())[0]["pose_err_mm"] is None


def test_episode_result_checks_pose_fields():
    res = EpisodeResult(success=True, steps=3, pose_err_mm=5.0, yaw_err_deg=1.0, pose_err_approach_mm=9.0, commits=1)
    assert (res.pose_err_mm, res.commits) == (5.0, 1)
    with pytest.raises(ValueError, match="pose_err_mm"):
        EpisodeResult(success=True, steps=3, pose_err_mm=float("nan"))
    with pytest.raises(ValueError, match="commits"):
        EpisodeResult(success=True, steps=3, commits=-1)


def test_phase_table_gives_each_cells_median_steps_per_phase():
    from devigrasp.bench.report import render_phases

    base = {"policy": "thm", "level": "none", "terrain": "slope", "objects": "seen"}
    records = [dict(base, phase_steps={"approach": 60, "align": 4}),
               dict(base, phase_steps={"approach": 20, "align": 6, "grasp": 9}),
               dict(base, phase_steps={"approach": 30, "align": 5}),
               dict(base, phase_steps=None),  # a policy without phases: not counted
               dict(base, policy="oracle", phase_steps={"approach": 22})]
    text = render_phases(records, ["oracle", "thm"])
    lines = [ln for ln in text.splitlines() if ln.startswith("| ")]
    assert lines[0].split("|")[5:8] == [" approach ", " align ", " grasp "]
    oracle, thm = lines[1], lines[2]
    assert oracle.startswith("| oracle") and [c.strip() for c in oracle.split("|")[5:8]] == ["22", "0", "0"]
    assert thm.startswith("| thm") and [c.strip() for c in thm.split("|")[5:8]] == ["30", "5", "0"]
    assert render_phases([dict(base, phase_steps=None)], ["thm"]) == ""
