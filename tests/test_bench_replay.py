"""``devigrasp replay``: one recorded episode run again, step by step."""

from __future__ import annotations

import csv
import json

import pytest

from devigrasp.bench.replay import COLUMNS, find_record, lean_contact_of, replay
from devigrasp.cli import main as cli_main


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A results folder with one short real episode of a moving table (6 steps)."""
    out = tmp_path_factory.mktemp("replay") / "run"
    rc = cli_main(["bench", "--policy", "oracle", "--level", "none", "--motion", "dq1", "--episodes", "1",
                   "--seeds", "3", "--max-steps", "6", "--workers", "1", "--out", str(out), "--quiet"])
    assert rc == 0
    return out


def test_a_replay_reproduces_the_record_and_traces_every_step(recorded, tmp_path, capsys):
    record = json.loads((recorded / "episodes.jsonl").read_text().splitlines()[0])
    rec, outcome, rows = replay(recorded, record["key"])
    assert rec == record
    assert (outcome.success, outcome.steps, outcome.failure_reason) == (
        record["success"], record["steps"], record["failure_reason"])
    assert [r["step"] for r in rows] == list(range(record["steps"] + 1))  # the reset, then each step
    assert rows[-1]["phase"] == "approach" and rows[-1]["v_cmd"] > 0.1  # walking to the table
    assert rows[-1]["object_x"] < rows[0]["object_x"]  # and nearer it

    path, png = tmp_path / "trace.csv", tmp_path / "trace.png"
    assert cli_main(["replay", str(recorded), record["key"], "--csv", str(path), "--plot", str(png), "--quiet"]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "as recorded" in capsys.readouterr().out
    with open(path) as f:
        table = list(csv.DictReader(f))
    assert tuple(table[0]) == COLUMNS and len(table) == len(rows)


def test_a_key_the_folder_does_not_hold_is_named_with_keys_it_does(recorded, capsys):
    key = json.loads((recorded / "episodes.jsonl").read_text().splitlines()[0])["key"]
    with pytest.raises(ValueError, match="keys look like: " + key.replace("|", r"\|")):
        find_record(recorded, "oracle|none|flat|seen|99|0|dq1")
    assert cli_main(["replay", str(recorded), "thm|none|flat|seen|3|0"]) == 2
    assert "no episode 'thm|none|flat|seen|3|0'" in capsys.readouterr().err


def test_a_run_of_another_episode_function_is_not_replayed(tmp_path):
    (tmp_path / "run.json").write_text(json.dumps({"fixed": {"episode_fn": "my.module:episode"}}))
    with pytest.raises(ValueError, match="run_episode_lean_contact"):
        lean_contact_of(tmp_path)
    (tmp_path / "run.json").write_text(json.dumps(
        {"fixed": {"episode_fn": "devigrasp.bench.episode:run_episode_lean_contact"}}))
    assert lean_contact_of(tmp_path) is True
    (tmp_path / "run.json").write_text(json.dumps({"fixed": {"episode_fn": "devigrasp.task:run_episode"}}))
    assert lean_contact_of(tmp_path) is False  # an older folder's name of the default function


def test_bad_output_paths_are_refused_before_anything_runs(recorded, capsys):
    assert cli_main(["replay", str(recorded), "k", "--csv", "trace.txt"]) == 2
    assert "--csv takes a .csv path" in capsys.readouterr().err
    assert cli_main(["replay", str(recorded), "k", "--plot", "trace.jpg"]) == 2
    assert "--plot takes a .png path" in capsys.readouterr().err
