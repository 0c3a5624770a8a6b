"""``devigrasp bench --video failures[:N]``: the failed episodes of each cell run again with a
video, the replays noted, and table.md linking the videos from its failure table."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from devigrasp.bench import BenchConfig, BenchConfigError, read_records, run_bench
from devigrasp.bench.videos import DEFAULT_PER_CELL, REPLAYS_FILE, parse_video, read_replays
from devigrasp.cli import main as cli_main


def config(fn="bench_fakes:filmed_episode", **kw) -> BenchConfig:
    return BenchConfig(**{"policies": "raw,thm", "levels": "hard", "episodes": 6, "seeds": "0,1",
                          "episode_fn": fn, **kw})


def first_failures(records, policy, n):
    failed = sorted((r for r in records if r["policy"] == policy and not r["success"]),
                    key=lambda r: (r["seed"], r["index"]))
    return [r["key"] for r in failed[:n]]


def test_the_flag_takes_failures_or_failures_n():
    assert parse_video("failures") == DEFAULT_PER_CELL and parse_video("failures:2") == 2
    for bad in ("failure", "failures:0", "failures:x", "all"):
        with pytest.raises(BenchConfigError, match="--video takes failures or failures:N"):
            parse_video(bad)


def test_bad_video_flag_is_a_clear_cli_error(tmp_path, capsys):
    rc = cli_main(["bench", "--episode-fn", "bench_fakes:fake_episode", "--out", str(tmp_path / "x"),
                   "--quiet", "--video", "some"])
    assert rc == 2 and "--video takes failures or failures:N with N ≥ 1" in capsys.readouterr().err


def test_first_failures_of_each_cell_are_filmed_linked_and_a_rerun_films_only_what_is_missing(tmp_path):
    out = tmp_path / "run"
    run_bench(config(), out, quiet=True, failure_videos=2)
    records = read_records(out)
    replays = read_replays(out)
    wanted = first_failures(records, "raw", 2) + first_failures(records, "thm", 2)
    assert len(wanted) == 4 and sorted(replays) == sorted(wanted)
    assert all(r["video_path"] is None for r in records)           # the recorded episodes are untouched
    for key in wanted:
        entry = replays[key]
        assert entry["reproduced"] is True and (out / entry["video"]).read_text() == f"video of {key}\n"
    policy, level, terrain, objects, seed, index = wanted[0].split("|")
    assert replays[wanted[0]]["video"] == f"videos/{policy}_{level}_{terrain}_{objects}_s{seed}_e{int(index):04d}.mp4"
    table = (out / "table.md").read_text().split("## Failures")[1]
    raw_failed = sum(1 for r in records if r["policy"] == "raw" and not r["success"])
    row = next(line for line in table.splitlines() if line.startswith("| raw |"))
    links = ", ".join(f"[s{k.split('|')[4]} e{k.split('|')[5]}]({replays[k]['video']})" for k in wanted[:2])
    assert row.startswith(f"| raw | hard | flat | seen | {raw_failed} / 12 | ") and row.endswith(f"| {links} |")
    # a rerun with a larger N runs no episode and films the third failure of each cell only
    again = run_bench(config(), out, quiet=True, failure_videos=3)
    assert again.ran == 0
    lines = (out / REPLAYS_FILE).read_text().splitlines()
    third = first_failures(records, "raw", 3)[2:] + first_failures(records, "thm", 3)[2:]
    assert [json.loads(line)["key"] for line in lines[4:]] == third


def test_a_video_made_during_the_run_counts_toward_n(tmp_path):
    out = tmp_path / "k"
    run_bench(config(videos=1, seeds="0"), out, quiet=True, failure_videos=1)
    records = {r["key"]: r for r in read_records(out)}
    # with these draws thm fails its episode 0 (filmed during the run: --videos 1), raw succeeds there
    assert not records["thm|hard|flat|seen|0|0"]["success"] and records["raw|hard|flat|seen|0|0"]["success"]
    first_raw = first_failures(records.values(), "raw", 1)[0]
    assert list(read_replays(out)) == [first_raw]
    table = (out / "table.md").read_text().split("## Failures")[1]
    assert "[s0 e0](videos/thm_hard_flat_seen_s0_e0000.mp4) |" in table


def test_a_replay_that_ends_otherwise_is_flagged(tmp_path, capsys):
    out = tmp_path / "shy"
    run_bench(config("bench_fakes:camera_shy_episode", seeds="0"), out, quiet=False, failure_videos=1)
    err = capsys.readouterr().err
    records = read_records(out)
    replays = read_replays(out)
    firsts = [first_failures(records, p, 1)[0] for p in ("raw", "thm")]
    assert list(replays) == firsts
    for key in firsts:
        assert replays[key]["reproduced"] is False and replays[key]["success"] is True
        assert f"the replay of {key} for its video ended otherwise" in err
        link = f"[s0 e{key.split('|')[5]}]({replays[key]['video']}) (replay ended otherwise) |"
        assert link in (out / "table.md").read_text().split("## Failures")[1]
    assert "videos 2/2 episodes" in err                                  # the replays' own progress line


def test_a_real_failing_episode_is_filmed_as_an_mp4(tmp_path):
    """The real episode function, the oracle at level none with a 3-step limit: a timeout,
    filmed by its replay (about 3 s)."""
    out = tmp_path / "real"
    rc = cli_main(["bench", "--policy", "oracle", "--level", "none", "--episodes", "1", "--max-steps", "3",
                   "--out", str(out), "--video", "failures:1", "--quiet"])
    assert rc == 0
    (record,) = read_records(out)
    assert record["failure_reason"] == "timeout" and record["video_path"] is None
    video = out / "videos" / "oracle_none_flat_seen_s0_e0000.mp4"
    assert video.stat().st_size > 1000 and video.read_bytes()[4:8] == b"ftyp"      # an MP4 container
    assert read_replays(out)[record["key"]] == {
        "key": record["key"], "video": "videos/oracle_none_flat_seen_s0_e0000.mp4", "reproduced": True,
        "success": False, "steps": 3, "failure_reason": "timeout"}
    assert "[s0 e0](videos/oracle_none_flat_seen_s0_e0000.mp4)" in (out / "table.md").read_text()
    assert Path(out / "table.md").read_text().count("## Failures") == 1
