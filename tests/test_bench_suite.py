"""``devigrasp bench --suite paper|quick``: which cells the paper's tables need, and one run of
them into one resumable folder (fake episodes)."""

from __future__ import annotations

import importlib.util

import json
from collections import Counter
from pathlib import Path

import pytest

from devigrasp.bench import BenchConfigError, read_records
from devigrasp.bench.checkpoints import MODELS_DIR
from devigrasp.bench.spec import tma_ready
from devigrasp.bench.suite import suite_configs, suite_plan
from devigrasp.cli import main as cli_main

# the learned fusion's row runs where onnxruntime and its shipped model are
CLASSICAL = ("oracle", "raw", "ema", "kalman", "thm") + (("tma",) if tma_ready() else ())
LEARNED = ("teacher", "student")
LEVELS = ("none", "easy", "medium", "difficult", "hard")


def expected_cells(learned: bool) -> dict[str, set[tuple]]:
    pols = CLASSICAL + (LEARNED if learned else ())
    cells = {
        "table2": {(p, lvl, "flat", "seen", "static") for p in pols for lvl in LEVELS},
        "table4": {(p, "difficult", t, "seen", "static") for p in pols for t in ("rough", "slope", "stairs")},
        "unseen": {(p, "difficult", "flat", "unseen", "static") for p in pols},
        "table5": {(p, lvl, "flat", "seen", m) for p in pols for lvl in ("none", "difficult") for m in ("dq1", "dq2")},
    }
    if learned:  # the ablation rows with a shipped checkpoint: student.pt and student_pointer.pt
        cells["table3"] = {(p, "difficult", "flat", "seen", "static") for p in ("student-tma", "student-ga-tma")}
    return cells


@pytest.mark.parametrize("learned", [True, False])
def test_paper_plan_has_every_table_cell_once(learned):
    groups = suite_plan("paper", learned=learned)
    want = expected_cells(learned)
    assert [g.name for g in groups] == ["table2"] + ["table3"] * learned + ["table4", "unseen", "table5"]
    assert {g.name: set(g.cells()) for g in groups} == want
    every = [c for g in groups for c in g.cells()]
    # per policy: Table 2's 5 levels, Table 4's 3 terrains, the unseen cell, Table 5's 4 motion cells
    n_policies = len(CLASSICAL) + (len(LEARNED) if learned else 0)
    assert len(every) == len(set(every)) == 13 * n_policies + (2 if learned else 0)


def test_quick_is_the_same_cells_at_two_episodes_and_one_seed():
    paper = suite_configs("paper", learned=True, episode_fn="bench_fakes:fake_episode")
    quick = suite_configs("quick", learned=True, episode_fn="bench_fakes:fake_episode")
    assert [set(g.cells()) for g, _ in paper] == [set(g.cells()) for g, _ in quick]
    assert {(c.episodes, c.seeds) for _, c in paper} == {(10, (160, 161, 162))}
    assert {(c.episodes, c.seeds) for _, c in quick} == {(2, (0,))}
    # each group's config is the grid of its cells, learned policies on their shipped checkpoints
    for group, config in quick:
        grid = {(p, lvl, t, config.objects, m) for t in config.terrains for m in config.motions
                for p in config.policies for lvl in config.levels}
        assert grid == set(group.cells())
    checkpoints = {p: Path(c).name for _, c in quick for p, c in c.checkpoints.items()}
    assert checkpoints == {"teacher": "teacher_pointer_lift_ppo.pt", "student": "student_pointer.pt",
                           "student-tma": "student.pt", "student-ga-tma": "student_pointer.pt"}
    assert all(Path(c).parent == MODELS_DIR for _, c in quick for c in c.checkpoints.values())
    override = suite_configs("quick", episodes=5, seeds=[7, 8], learned=False)
    assert {(c.episodes, c.seeds) for _, c in override} == {(5, (7, 8))}


def test_bad_suite_input_names_the_choices():
    with pytest.raises(BenchConfigError, match="valid suites: paper, quick"):
        suite_plan("full")
    with pytest.raises(BenchConfigError, match="--checkpoint given for student-cnn, which suite 'quick' does not run; its policies: oracle, raw"):
        suite_configs("quick", learned=True, checkpoints={"student-cnn": "/x.pt"})


def test_cli_suite_quick_runs_every_cell_into_one_resumable_folder(tmp_path, capsys):
    out = tmp_path / "quick"
    args = ["bench", "--suite", "quick", "--episode-fn", "bench_fakes:fake_episode", "--out", str(out), "--quiet"]
    assert cli_main(args) == 0
    records = read_records(out)
    cells = Counter((r["policy"], r["level"], r["terrain"], r["objects"], r["motion"]) for r in records)
    # the learned rows and Table 3 run only where torch is installed (the suite leaves them out otherwise)
    learned = importlib.util.find_spec("torch") is not None
    want = set().union(*expected_cells(learned).values())
    assert set(cells) == want and set(cells.values()) == {2}
    assert {r["seed"] for r in records} == {0}
    tex = (out / "tables.tex").read_text()
    assert r"\label{tab:levels-flat-seen}" in tex and r"\label{tab:terrains-difficult-seen}" in tex
    assert (r"\label{tab:ablation-difficult-flat-seen}" in tex) == learned and r"\label{tab:levels-flat-unseen}" in tex
    assert r"\label{tab:motions-flat-seen}" in tex
    assert len(json.loads((out / "run.json").read_text())["runs"]) == (5 if learned else 4)
    assert cli_main(args) == 0                                   # resumes: nothing left to run
    assert len(read_records(out)) == len(records)
    assert cli_main(args[:-1]) == 0
    assert f"suite quick: 0 episodes run, {2 * len(want)} already in" in capsys.readouterr().out


def test_cli_suite_refuses_grid_flags(tmp_path, capsys):
    rc = cli_main(["bench", "--suite", "paper", "--policy", "raw", "--terrain", "rough", "--out", str(tmp_path / "x"),
                   "--episode-fn", "bench_fakes:fake_episode", "--quiet"])
    assert rc == 2
    assert "--suite paper sets the cells itself; drop --policy, --terrain" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
