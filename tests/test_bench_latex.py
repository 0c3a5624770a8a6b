"""``devigrasp report DIR --latex``: the paper's tables in LaTeX from a hand-made summary."""

from __future__ import annotations

import json

from devigrasp.bench.latex import render_latex, tex
from devigrasp.bench.metrics import wilson
from devigrasp.bench.report import render_table


def row(policy, level, sr, aes, asts, as_l1, terrain="flat", objects="seen", n=30):
    lo, hi = wilson(round(sr * n / 100), n)
    return {"policy": policy, "level": level, "terrain": terrain, "objects": objects, "episodes": n,
            "SR": sr, "SR_lo": lo, "SR_hi": hi, "AES": aes, "ASTS": asts, "AS_L1": as_l1}


ROWS = [
    row("raw", "easy", 40.0, 100.9, 61.2, 0.372), row("raw", "hard", 30.0, 108.3, 79.7, 0.372),
    row("thm", "easy", 70.0, 75.3, 54.8, 0.291), row("thm", "hard", 50.0, 88.1, None, 0.287),
    row("raw", "hard", 10.0, 130.6, 81.6, 0.311, terrain="rough"),
    row("thm", "hard", 60.0, 92.1, 64.1, 0.290, terrain="rough"),
    row("student-tma", "hard", 0.0, 150.0, None, 0.400),
    row("student-ga-tma", "hard", 56.7, 82.6, 58.3, 0.289),
]


def test_levels_table_is_the_papers_table_2_with_bold_best_and_intervals():
    text = render_latex(ROWS)
    main = text.split(r"\begin{table*}[t]")[1].split(r"\end{table*}")[0]
    assert r"\begin{tabular}{@{}l*{8}{c}@{}}" in main and r"\toprule" in main and r"\bottomrule" in main
    assert (r"\multirow{2}{*}{\textbf{Model}} & \multicolumn{4}{c}{\textbf{Easy}} & "
            r"\multicolumn{4}{c}{\textbf{Hard}} \\") in main
    assert r"\cmidrule(lr){2-5} \cmidrule(lr){6-9}" in main
    assert (r" & \textbf{AES} $\downarrow$ & \textbf{ASTS} $\downarrow$ & \textbf{AS-L1} $\downarrow$ & "
            r"\textbf{SR (\%)} $\uparrow$ & \textbf{AES} $\downarrow$") in main
    # 21 of 30 is 70.0 [52--83]; thm is best at easy in every column
    assert (r"thm & \textbf{75.3} & \textbf{54.8} & \textbf{0.291} & \textbf{70.0} {\scriptsize [52--83]} & "
            r"88.1 & -- & \textbf{0.287} & 50.0 {\scriptsize [33--67]} \\") in main
    assert r"raw & 100.9 & 61.2 & 0.372 & 40.0 {\scriptsize [25--58]} & 108.3 & 79.7 & 0.372 & 30.0 {\scriptsize [17--48]} \\" in main
    # a variant run at hard only: dashes at easy
    assert r"student-tma & -- & -- & -- & -- & 150.0 & -- & 0.400 & 0.0 {\scriptsize [0--11]} \\" in main
    assert r"(30 episodes per cell)" in main and r"\label{tab:levels-flat-seen}" in main


def test_terrain_table_groups_each_policy_with_multirow_and_leaves_one_terrain_policies_out():
    text = render_latex(ROWS)
    terrains = text.split(r"\label{tab:levels-rough-seen}")[1].split(r"\label{tab:terrains-hard-seen}")[0]
    assert r"\begin{tabular}{@{}llcccc@{}}" in terrains
    assert r"\multirow{2}{*}{raw} & Flat & 108.3 & 79.7 & 0.372 & 30.0 {\scriptsize [17--48]} \\" in terrains
    assert r" & Rough & 130.6 & 81.6 & 0.311 & 10.0 {\scriptsize [3--26]} \\" in terrains
    assert ("\\midrule\n\\multirow{2}{*}{thm} & Flat & \\textbf{88.1} & -- & \\textbf{0.287} & 50.0 {\\scriptsize [33--67]} \\\\\n"
            " & Rough & 92.1 & \\textbf{64.1} & 0.290 & \\textbf{60.0} {\\scriptsize [42--75]} \\\\\n\\bottomrule") in terrains
    assert "student" not in terrains  # run on flat only


def test_ablation_table_uses_the_papers_row_names():
    text = render_latex(ROWS)
    ablation = text.split(r"\label{tab:terrains-hard-seen}")[1]
    assert r"\textbf{Setting} & \textbf{AES} $\downarrow$" in ablation
    assert r"+ THM + TMA & 150.0 & -- & 0.400 & 0.0 {\scriptsize [0--11]} \\" in ablation
    assert r"+ GA + THM + TMA & \textbf{82.6} & 58.3 & \textbf{0.289} & \textbf{56.7} {\scriptsize [39--73]} \\" in ablation
    assert r"\label{tab:ablation-hard-flat-seen}" in ablation and ablation.count(r"\begin{table}") == 1


def test_markdown_shows_the_same_interval_format():
    table = render_table(ROWS)
    assert "| thm | **75.3** | **54.8** | **0.291** | **70.0** [52–83] | 88.1 | – | **0.287** | 50.0 [33–67] |" in table


def test_special_characters_are_escaped():
    assert tex("occ_p=0.3 & 50% #1 {x}") == r"occ\_p=0.3 \& 50\% \#1 \{x\}"
    custom = [row("thm", "depth=0.3,occ_p=0.5", 50.0, 90.0, 60.0, 0.3), row("raw", "depth=0.3,occ_p=0.5", 40.0, 95.0, 61.0, 0.3)]
    text = render_latex(custom)
    assert r"\multicolumn{4}{c}{\textbf{Depth=0.3,occ\_p=0.5}}" in text


def test_report_latex_flag_writes_tables_tex_beside_table_md(tmp_path):
    from devigrasp.cli import main as cli_main

    records = []
    for policy, wins in (("raw", 1), ("thm", 3)):
        for i in range(4):
            records.append({"key": f"{policy}|easy|flat|seen|0|{i}", "policy": policy, "level": "easy",
                            "terrain": "flat", "objects": "seen", "seed": 0, "index": i, "object": "box",
                            "category": "box", "split": "seen", "success": i < wins, "steps": 60 if i < wins else 150,
                            "failure_reason": None if i < wins else "timeout", "as_l1": 0.3, "error": False})
    (tmp_path / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    assert cli_main(["report", str(tmp_path), "--latex", "--no-plots", "--quiet"]) == 0
    text = (tmp_path / "tables.tex").read_text()
    assert (tmp_path / "table.md").exists()
    assert r"thm & \textbf{82.5} & 60.0 & 0.300 & \textbf{75.0} {\scriptsize [30--95]} \\" in text
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert [(r["policy"], round(r["SR_lo"], 1), round(r["SR_hi"], 1)) for r in summary] == [
        ("raw", 4.6, 69.9), ("thm", 30.1, 95.4)]


def test_moving_cells_stay_out_of_the_static_tables():
    moving = [{**row("thm", "easy", 10.0, 140.0, 99.0, 0.5), "motion": "dq1", "pose_err_mm": 99.0},
              {**row("thm", "easy", 20.0, 130.0, 98.0, 0.5), "motion": "dq2"}]
    static = [{**r, "motion": "static", "pose_err_mm": 5.0 if r["policy"] == "thm" else None} for r in ROWS]
    table = render_table(static + moving)
    levels = table.split("## Visual degradation — terrain flat, objects seen")[1].split("## Visual degradation")[0]
    assert "| thm | **75.3** | **54.8** | **0.291** | **70.0** [52–83] |" in levels and "140.0" not in levels
    assert "5.0 / –" in levels and "99.0" not in levels.split("### Pose error")[1]
    assert "140.0" not in render_latex(static + moving)


def test_moving_table_cells_get_the_papers_table_5():
    cells = [({"motion": "dq1", "OSSR": 50.0}, "thm", 60.0, 70.0), ({"motion": "dq2", "OSSR": 30.0}, "thm", 40.0, 75.0),
             ({"motion": "dq1", "OSSR": 86.7}, "oracle", 90.0, 60.0), ({"motion": "static", "OSSR": 76.7}, "thm", 80.0, 65.0)]
    rows = [{**row(p, "difficult", sr, 90.0, asts, 0.3), **extra} for extra, p, sr, asts in cells]
    table5 = render_latex(rows).split(r"\label{tab:levels-flat-seen}")[1]
    assert r"\begin{tabular}{@{}ll*{3}{c}@{}}" in table5 and r"\label{tab:motions-flat-seen}" in table5
    assert ("thm & static & 80.0 {\\scriptsize [63--90]} & 76.7 & 65.0 \\\\\n"
            " & dq1 & 60.0 {\\scriptsize [42--75]} & 50.0 & 70.0 \\\\\n"
            " & dq2 & 40.0 {\\scriptsize [25--58]} & 30.0 & 75.0 \\\\\n\\midrule\n"
            "oracle & dq1 & \\textbf{90.0} {\\scriptsize [74--97]} & \\textbf{86.7} & \\textbf{60.0} \\\\") in table5
    assert r"\label{tab:motions" not in render_latex(ROWS)                 # no moving cell, no Table 5


def test_a_cell_that_lifted_nothing_is_bold_in_no_step_or_smoothness_column():
    """A fall ends an episode early and a stand-still moves smoothly: SR 0 wins no AES or AS-L1."""
    rows = [row("thm", "hard", 50.0, 120.0, 110.0, 0.600), row("student", "hard", 0.0, 20.6, None, 0.189),
            row("raw", "hard", 10.0, 140.0, 115.0, 0.700)]
    table = render_table(rows)
    assert "| student | 20.6 | – | 0.189 | 0.0 [0–11] |" in table
    assert "| thm | **120.0** | **110.0** | **0.600** | **50.0** [33–67] |" in table
    assert r"student & 20.6 & -- & 0.189 & 0.0 {\scriptsize [0--11]} \\" in render_latex(rows)
