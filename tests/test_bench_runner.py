"""The benchmark runner on fake episode functions (tests/bench_fakes.py): planning, seeding,
resume after SIGKILL, worker faults, flags, report files, Ray."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest

from devigrasp.bench import (
    SUMMARY_FIELDS,
    BenchConfig,
    BenchConfigError,
    BenchError,
    EpisodeFunctionError,
    ResultStore,
    plan_episodes,
    read_records,
    run_bench,
)
from devigrasp.bench.runner import run_specs
from devigrasp.cli import main as cli_main

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent
FAKE = "bench_fakes:fake_episode"


def config(**kw) -> BenchConfig:
    base = {"policies": "raw,thm", "levels": "easy,hard", "episodes": 6, "seeds": "0,1", "episode_fn": FAKE}
    return BenchConfig(**{**base, **kw})


def comparable(records):
    """Records keyed by episode, without what depends on the clock."""
    return {r["key"]: {k: v for k, v in r.items() if k != "wall_time_s"} for r in records}


def file_keys(out: Path) -> list[str]:
    return [json.loads(line)["key"] for line in (out / "episodes.jsonl").read_text().splitlines()]


# ------------------------------------------------------------------------------ planning


def test_keys_seeds_and_objects_are_planned_as_documented():
    cfg = config(episodes=12, seeds="3")
    plan = plan_episodes(cfg)
    assert len(plan) == 2 * 2 * 12 and len({s.key for s, _ in plan}) == len(plan)
    spec = plan[0][0]
    assert spec.key == "raw|easy|flat|seen|3|0"
    digest = hashlib.sha256(b"devigrasp-bench/v1|flat|seen|3|0").digest()
    assert spec.episode_seed == int.from_bytes(digest[:8], "big") >> 1
    # Policies and levels meet the same scene and object for the same (terrain, objects, seed, index).
    by_index = {}
    for s, _ in plan:
        by_index.setdefault(s.index, set()).add((s.episode_seed, s.object))
    assert all(len(v) == 1 for v in by_index.values())
    # Indices cycle through a permutation of the object set: n consecutive episodes, n objects.
    from devigrasp.sim.objects import object_library

    n = len(object_library("seen"))
    objects = [s.object for s, _ in plan_episodes(config(policies="raw", levels="easy", episodes=2 * n, seeds="0"))]
    assert Counter(objects) == Counter({o.name: 2 for o in object_library("seen")})
    assert len(set(objects[:n])) == n


def test_user_object_directory(tmp_path):
    import trimesh

    for name, size in (("a_box", (0.05, 0.05, 0.08)), ("b_box", (0.04, 0.06, 0.1))):
        trimesh.creation.box(size).export(tmp_path / f"{name}.obj")
    (tmp_path / "notes.txt").write_text("not an object")
    cfg = config(objects=str(tmp_path), policies="raw", levels="easy", episodes=4, seeds="0")
    plan = plan_episodes(cfg)
    assert {s.object for s, _ in plan} == {str(tmp_path / "a_box.obj"), str(tmp_path / "b_box.obj")}
    assert {(e.category, e.split) for _, e in plan} == {("user", "user")}
    outcome = run_bench(cfg, tmp_path / "out", quiet=True, report=False)
    assert outcome.ran == 4


# --------------------------------------------------------------------------- run + resume


def test_an_archived_folder_s_gzipped_records_are_read(tmp_path):
    import gzip

    out = tmp_path / "run"
    run_bench(config(), out, quiet=True)
    records = read_records(out)
    path = out / "episodes.jsonl"
    (out / "episodes.jsonl.gz").write_bytes(gzip.compress(path.read_bytes()))
    path.unlink()
    assert read_records(out) == records


def test_an_archived_folder_resumes_from_its_gzipped_records(tmp_path):
    import gzip

    out = tmp_path / "run"
    half = config(episodes=1)
    run_bench(half, out, quiet=True)
    path = out / "episodes.jsonl"
    first = path.read_bytes()
    (out / "episodes.jsonl.gz").write_bytes(gzip.compress(first))
    path.unlink()
    outcome = run_bench(config(), out, quiet=True)
    assert outcome.skipped == len(first.splitlines()) and outcome.ran == outcome.planned - outcome.skipped
    assert not (out / "episodes.jsonl.gz").exists()
    assert path.read_bytes().startswith(first)


def test_a_finished_archived_folder_resumes_without_a_change(tmp_path):
    """Every planned episode in: the resume runs nothing, leaves the records packed and
    run.json as it was, and still refuses other fixed settings."""
    import gzip

    out = tmp_path / "run"
    run_bench(config(), out, quiet=True, report=False)
    path = out / "episodes.jsonl"
    (out / "episodes.jsonl.gz").write_bytes(gzip.compress(path.read_bytes()))
    path.unlink()
    (out / ".lock").unlink()
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    outcome = run_bench(config(), out, quiet=True, report=False)
    assert (outcome.ran, outcome.skipped) == (0, outcome.planned)
    assert outcome.rows and {p.name: p.read_bytes() for p in out.iterdir()} == before
    with pytest.raises(BenchConfigError, match="other settings"):
        run_bench(config(max_steps=7), out, quiet=True, report=False)


def test_serial_run_resume_and_summary(tmp_path):
    out = tmp_path / "run"
    outcome = run_bench(config(), out, quiet=True)
    assert (outcome.planned, outcome.ran, outcome.skipped, outcome.errors) == (48, 48, 0, 0)
    again = run_bench(config(), out, quiet=True)
    assert (again.ran, again.skipped) == (0, 48)
    keys = file_keys(out)
    assert len(keys) == 48 == len(set(keys))
    rows = json.loads((out / "summary.json").read_text())
    assert len(rows) == 4 and all(tuple(r) == SUMMARY_FIELDS for r in rows)
    records = read_records(out)
    for row in rows:
        cell = [r for r in records if (r["policy"], r["level"]) == (row["policy"], row["level"])]
        assert row["episodes"] == 12
        assert row["SR"] == pytest.approx(100 * sum(r["success"] for r in cell) / 12)
    for name in ("summary.csv", "table.md", "sr_vs_level.png", "as_l1_vs_level.png", "per_object_sr.png",
                 "failure_reasons.png", "run.json"):
        assert (out / name).stat().st_size > 0, name
    r0 = records[0]
    for field in ("seed", "object", "category", "split", "terrain", "level", "policy", "steps", "success",
                  "failure_reason", "wall_time_s", "as_l1", "episode_seed"):
        assert field in r0


def test_pose_errors_reach_records_summary_and_table_and_old_records_still_report(tmp_path):
    import statistics

    from devigrasp.bench.pose import POSE_FIELDS
    from devigrasp.bench.report import write_report

    out = tmp_path / "pose"
    run_bench(config(policies="oracle,thm", levels="easy", episodes=8, seeds="0"), out, quiet=True)
    records = read_records(out)
    assert all(k in r for r in records for k in POSE_FIELDS)
    assert all(r[k] is None for r in records if r["policy"] == "oracle" for k in POSE_FIELDS)
    thm = [r for r in records if r["policy"] == "thm"]
    committed = [r for r in thm if r["pose_err_mm"] is not None]
    assert committed  # 80 % of the fake estimator episodes commit
    rows = {r["policy"]: r for r in json.loads((out / "summary.json").read_text())}
    assert rows["thm"]["pose_err_mm"] == pytest.approx(statistics.median(r["pose_err_mm"] for r in committed))
    assert rows["thm"]["yaw_err_deg"] == pytest.approx(statistics.median(r["yaw_err_deg"] for r in committed))
    assert rows["thm"]["pose_err_approach_mm"] == pytest.approx(
        statistics.median(r["pose_err_approach_mm"] for r in thm))
    assert rows["oracle"]["pose_err_mm"] is None and rows["oracle"]["yaw_err_deg"] is None
    table = (out / "table.md").read_text()
    section = table.split("### Pose error — terrain flat, objects seen")[1].split("\n## ")[0]
    assert "| thm | " in section and "| oracle |" not in section
    # a results folder written before the pose errors existed: no such keys, still reports (null)
    lines = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    (out / "episodes.jsonl").write_text("".join(
        json.dumps({k: v for k, v in r.items() if k not in POSE_FIELDS}) + "\n" for r in lines))
    write_report(out, plots=False, quiet=True, paired="oracle")
    rows = json.loads((out / "summary.json").read_text())
    assert all(tuple(r) == SUMMARY_FIELDS and r["pose_err_mm"] is None for r in rows)
    table = (out / "table.md").read_text()
    assert "Pose error" not in table and "## Paired against oracle" in table
    assert (out / "summary.csv").read_text().splitlines()[1].endswith(",,,")


def test_pool_gives_the_serial_records_on_long_lived_workers(tmp_path):
    serial = run_bench(config(), tmp_path / "serial", quiet=True, report=False)
    pooled = run_bench(config(), tmp_path / "pool", workers=2, quiet=True, report=False)
    assert serial.ran == pooled.ran == 48
    assert comparable(read_records(tmp_path / "serial")) == comparable(read_records(tmp_path / "pool"))
    pids = {r["extra"]["pid"] for r in run_specs(plan_episodes(config(episodes=3)), "bench_fakes:pid_episode", 2)}
    assert len(pids) <= 2  # two workers served all 24 episodes: caches live across episodes


def test_grid_may_grow_but_fixed_settings_may_not(tmp_path):
    run_bench(config(policies="raw"), tmp_path, quiet=True, report=False)
    grown = run_bench(config(), tmp_path, quiet=True, report=False)
    assert (grown.ran, grown.skipped) == (24, 24)
    with pytest.raises(BenchConfigError, match="max_steps"):
        run_bench(config(max_steps=100), tmp_path, quiet=True)
    with ResultStore(tmp_path), pytest.raises(BenchError, match="another"):
        ResultStore(tmp_path)


def test_torn_last_line_is_dropped_and_rerun(tmp_path):
    run_bench(config(), tmp_path, quiet=True, report=False)
    path = tmp_path / "episodes.jsonl"
    data = path.read_bytes()
    last = data[:-1].rfind(b"\n") + 1
    path.write_bytes(data[: last + 25])  # a SIGKILL in the middle of the last write
    assert len(read_records(tmp_path)) == 47
    outcome = run_bench(config(), tmp_path, quiet=True, report=False)
    assert outcome.ran == 1
    keys = file_keys(tmp_path)
    assert len(keys) == 48 == len(set(keys))


def _bench_in_its_own_session(out, n_records: int):
    """Start the CLI bench on the slow fake episodes (its own session: the bench, its
    forkserver and workers share a process group) and return it, still running, once
    ``n_records`` records are on disk."""
    argv = [sys.executable, "-m", "devigrasp.cli", "bench", "--policy", "raw,thm", "--level", "easy,hard",
            "--episodes", "6", "--seeds", "0,1", "--episode-fn", "bench_fakes:slow_episode", "--workers", "2",
            "--out", str(out), "--quiet"]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), str(ROOT)])}
    proc = subprocess.Popen(argv, cwd=ROOT, env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    path, deadline = out / "episodes.jsonl", time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        if path.exists() and path.read_bytes().count(b"\n") >= n_records:
            break
        time.sleep(0.01)
    if proc.poll() is not None:
        err = proc.stderr.read().decode()
        proc.stderr.close()
        raise AssertionError(f"the bench ended before it could be stopped: {err}")
    return proc


def test_sigkill_mid_run_then_resume_loses_and_duplicates_nothing(tmp_path, monkeypatch):
    monkeypatch.setenv("DEVIGRASP_FAKE_WORK", "400")  # ~0.05 s per episode, here and in the workers
    out = tmp_path / "killed"
    proc = _bench_in_its_own_session(out, 5)
    path = out / "episodes.jsonl"
    try:
        os.killpg(proc.pid, signal.SIGKILL)  # the bench, its forkserver and its workers
    finally:
        proc.wait(10)
        proc.stderr.close()
    written = path.read_bytes().count(b"\n")
    assert 5 <= written < 48
    resumed = run_bench(config(episode_fn="bench_fakes:slow_episode"), out, workers=2, quiet=True, report=False)
    assert resumed.skipped == len(read_records(out)) - resumed.ran and resumed.ran <= 48 - written
    whole = run_bench(config(), tmp_path / "whole", quiet=True, report=False)
    keys = file_keys(out)
    assert len(keys) == len(set(keys)) == whole.planned
    assert comparable(read_records(out)) == comparable(read_records(tmp_path / "whole"))


def test_sigterm_stops_the_workers_and_keeps_the_finished_episodes(tmp_path, monkeypatch):
    """``kill PID`` of a bench ends it as Ctrl-C does: no worker or forkserver outlives it (one
    went on burning a core before), and what finished is on disk for a resume."""
    monkeypatch.setenv("DEVIGRASP_FAKE_WORK", "2000")
    out = tmp_path / "terminated"
    proc = _bench_in_its_own_session(out, 2)
    try:
        proc.send_signal(signal.SIGTERM)                 # the bench alone, not its group
        assert proc.wait(20) == 130
        err = proc.stderr.read().decode()
        assert "interrupted" in err and "resume" in err, err
        gone = False
        for _ in range(100):                            # its session: the forkserver, the workers
            try:
                os.killpg(proc.pid, 0)
            except ProcessLookupError:
                gone = True
                break
            time.sleep(0.05)
        assert gone, "a process of the bench outlived it"
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.stderr.close()
    assert 2 <= len(read_records(out)) < 48


# ---------------------------------------------------------------------------- faults


def test_episode_exceptions_become_recorded_failures(tmp_path):
    outcome = run_bench(config(episode_fn="bench_fakes:failing_episode"), tmp_path, workers=2, quiet=True)
    records = read_records(tmp_path)
    failed = [r for r in records if r["error"]]
    assert outcome.ran == 48 and outcome.errors == len(failed) == 8  # index 3 of 0..5, per cell and seed
    assert {r["index"] for r in failed} == {3}
    r = failed[0]
    assert r["failure_reason"] == "error:RuntimeError" and not r["success"] and r["as_l1"] is None
    assert "QP infeasible" in r["extra"]["message"] and "Traceback" in r["extra"]["traceback"]
    assert "Errored episodes" in (tmp_path / "table.md").read_text()


def test_nan_and_worker_crash_are_recorded(tmp_path):
    recs = run_specs(plan_episodes(config(policies="raw", levels="easy", seeds="0")), "bench_fakes:nan_episode")
    assert {r["failure_reason"] for r in recs if r["index"] % 2} == {"error:ValueError"}
    crashed = run_specs(plan_episodes(config(policies="raw", levels="easy", seeds="0")),
                        "bench_fakes:crash_episode", workers=2)
    died = [r for r in crashed if r["error"]]
    assert len(crashed) == 6 and [r["index"] for r in died] == [2]
    assert died[0]["failure_reason"] == "worker_died" and "SIGSEGV" in died[0]["extra"]["message"]


def test_missing_episode_function_is_a_clear_error_before_anything_runs(tmp_path):
    with pytest.raises(EpisodeFunctionError, match="no module 'no_such_module'"):
        run_bench(config(episode_fn="no_such_module:run_episode"), tmp_path / "a", quiet=True)
    with pytest.raises(EpisodeFunctionError, match="no episode function 'nope'"):
        run_bench(config(episode_fn="bench_fakes:nope"), tmp_path / "b", quiet=True)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


# ----------------------------------------------------------------------------- flags + CLI


def test_a_learned_policy_without_checkpoint_gets_the_shipped_one(tmp_path, monkeypatch):
    """No --checkpoint: ``assets/models/<policy>.pt`` (``DEFAULT_CHECKPOINTS`` maps the
    teacher to its best file) when it exists, else the clear error that lists what is shipped."""
    from devigrasp.bench import checkpoints

    monkeypatch.setattr(checkpoints, "MODELS_DIR", tmp_path)
    (tmp_path / "student.pt").write_bytes(b"x")
    cfg = config(policies="thm,student")
    assert cfg.checkpoints == {"student": str(tmp_path / "student.pt")}
    (tmp_path / f"{checkpoints.DEFAULT_CHECKPOINTS['student']}.pt").write_bytes(b"x")
    assert config(policies="student").checkpoints == {"student": str(tmp_path / "student_pointer.pt")}
    # a variant's name runs the shipped file that holds it
    assert config(policies="student-ga-tma,student-tma").checkpoints == {
        "student-ga-tma": str(tmp_path / "student_pointer.pt"), "student-tma": str(tmp_path / "student.pt")}
    with pytest.raises(BenchConfigError, match="shipped checkpoints in .*: student, student_pointer"):
        config(policies="teacher")
    # the teacher's default is the best measured one, not the paper-head file named after it
    (tmp_path / "teacher.pt").write_bytes(b"x")
    assert config(policies="teacher").checkpoints == {"teacher": str(tmp_path / "teacher.pt")}
    (tmp_path / f"{checkpoints.DEFAULT_CHECKPOINTS['teacher']}.pt").write_bytes(b"x")
    assert config(policies="teacher").checkpoints == {"teacher": str(tmp_path / "teacher_pointer_lift_ppo.pt")}
    assert config(policies="teacher", checkpoints={"teacher": str(tmp_path / "teacher.pt")}).checkpoints \
        == {"teacher": str(tmp_path / "teacher.pt")}


@pytest.mark.parametrize("flags, expected", [
    (["--policy", "vbc"], "valid policies: oracle, raw, ema, kalman, thm, tma, teacher, student"),
    (["--level", "extreme"], "valid levels: none, easy, medium, difficult, hard"),
    (["--terrain", "moon"], "valid terrains: flat, rough, slope, stairs"),
    (["--objects", "/no/such/objects"], "valid: seen, unseen, a .urdf/.obj/.stl file"),
    (["--policy", "student-noga"], "needs --checkpoint"),
    (["--policy", "student-noga", "--checkpoint", "/no/such.pt"], "checkpoint of 'student-noga' not found"),
    (["--seeds", "x"], "seeds must be integers"),
])
def test_bad_flags_list_the_valid_choices(tmp_path, capsys, flags, expected):
    rc = cli_main(["bench", "--out", str(tmp_path / "x"), "--episode-fn", FAKE, "--quiet", *flags])
    assert rc == 2
    assert expected in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_cli_bench_then_report(tmp_path, capsys):
    out = tmp_path / "cli"
    rc = cli_main(["bench", "--policy", "oracle,raw", "--level", "easy,difficult", "--terrain", "flat,rough",
                   "--objects", "unseen", "--episodes", "6", "--seeds", "0", "--videos", "1",
                   "--episode-fn", FAKE, "--out", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "| Policy | Easy AES ↓ | Easy ASTS ↓ | Easy AS-L1 ↓ | Easy SR (%) ↑ | Difficult AES ↓" in text
    assert "## Terrains — level difficult, objects unseen" in text and "| Rough |" in text
    records = read_records(out)
    videos = [r["video_path"] for r in records if r["video_path"]]
    assert len(videos) == 8 and all(r["index"] == 0 for r in records if r["video_path"])
    assert all(Path(v).parent == (out / "videos").resolve() for v in videos)
    (out / "summary.json").unlink()
    assert cli_main(["report", str(out), "--quiet"]) == 0
    rows = json.loads((out / "summary.json").read_text())
    csv_lines = (out / "summary.csv").read_text().splitlines()
    assert csv_lines[0] == ",".join(SUMMARY_FIELDS) and len(csv_lines) == len(rows) + 1 == 9
    assert cli_main(["report", str(out), "--quiet", "--no-plots", "--paired", "raw"]) == 0
    assert "| oracle | 6 |" in (out / "table.md").read_text().split("## Paired against raw — level easy, terrain flat")[1]
    assert cli_main(["report", str(out), "--quiet", "--paired", "thm"]) == 2
    assert "policies present: oracle, raw" in capsys.readouterr().err
    assert cli_main(["report", str(tmp_path / "empty")]) == 2
    assert "no episodes.jsonl" in capsys.readouterr().err


def test_ablation_table_for_student_variants():
    from devigrasp.bench.report import render_table

    row = {"level": "difficult", "terrain": "flat", "objects": "seen", "episodes": 10, "ASTS": 60.0, "AS_L1": 0.3}
    rows = [{**row, "policy": p, "SR": sr, "AES": aes}
            for p, sr, aes in (("student-noga", 46.2, 94.9), ("student-ga", 53.5, 89.1), ("student", 62.3, 82.6))]
    table = render_table(rows)
    assert "## Ablation — level difficult, terrain flat, objects seen" in table
    assert "| student | **82.6** | 60.0 | 0.300 | **62.3** |" in table  # equal columns (ASTS, AS-L1): no bold
    rows = [{**row, "policy": p, "SR": sr, "AES": aes}
            for p, sr, aes in (("student-ga-tma", 55.0, 120.0), ("student", 50.0, 121.0), ("student-cnn", 0.0, 150.0),
                               ("student-ga-thm", 40.0, 130.0), ("student-ga-cnn", 5.0, 149.0))]
    table = render_table(rows).split("## Ablation")[1]
    settings = [line.split(" | ")[0] for line in table.splitlines() if line.startswith("| ") and "---" not in line]
    assert settings == ["| Setting", "| plain (CNN + GRU) (student-cnn)", "| + GA (student-ga-cnn)",
                        "| + GA + THM (student-ga-thm)", "| + GA + THM + TMA (student-ga-tma)", "| student"]


# ------------------------------------------------------------------------------------ Ray


def test_ray_tasks_give_the_serial_records(tmp_path):
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"PYTHONPATH": os.pathsep.join([str(TESTS), str(ROOT)])}})
    try:
        cfg = config(policies="raw", episodes=4)
        run_bench(cfg, tmp_path / "ray", ray="auto", quiet=True, report=False)
        run_bench(config(policies="raw", episodes=4, episode_fn="bench_fakes:failing_episode"),
                  tmp_path / "ray-fail", ray="auto", quiet=True, report=False)
    finally:
        ray.shutdown()
    run_bench(cfg, tmp_path / "serial", quiet=True, report=False)
    assert comparable(read_records(tmp_path / "ray")) == comparable(read_records(tmp_path / "serial"))
    assert sum(r["error"] for r in read_records(tmp_path / "ray-fail")) == 4  # index 3, 2 levels × 2 seeds


def test_learned_policies_without_torch_fail_before_any_episode(tmp_path, monkeypatch):
    """The real episode function needs torch for teacher/student: without it the run stops at
    the boundary (an errored record would count as done and poison a resume)."""
    import importlib.util

    from devigrasp.bench import checkpoints

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "torch" else real(name, *a))
    monkeypatch.setattr(checkpoints, "MODELS_DIR", tmp_path)
    (tmp_path / "teacher.pt").write_bytes(b"x")
    with pytest.raises(BenchConfigError, match=r"teacher needs torch.*\.\[learn\]"):
        BenchConfig(policies="oracle,teacher", levels="none")
    BenchConfig(policies="oracle", levels="none")  # classical policies do not


def test_read_records_keeps_the_first_of_each_key_with_one_warning(tmp_path):
    import warnings

    lines = [{"key": f"k{i % 3}", "n": i} for i in range(7)] + [{"no": "key"}]
    (tmp_path / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in lines))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        records = read_records(tmp_path)
    assert [r["n"] for r in records] == [0, 1, 2]
    texts = [str(w.message) for w in caught]
    assert len(texts) == 2, texts  # the bad line, then all four repeats in one
    assert any("not an episode record" in t for t in texts)
    assert any(":4: episode k0 is listed twice and 3 more (lines up to 7); the first of each is kept" in t
               for t in texts)


def test_results_recorded_under_the_old_episode_function_path_still_resume(tmp_path):
    """Folders written before the episode runner moved to devigrasp.bench.episode recorded
    ``devigrasp.task:run_episode``: that path still loads, and such a folder accepts a run
    with the new default."""
    from devigrasp.bench.runner import load_episode_fn
    from devigrasp.bench.spec import DEFAULT_EPISODE_FN
    from devigrasp.bench.store import update_run_json

    assert load_episode_fn("devigrasp.task:run_episode") is load_episode_fn(DEFAULT_EPISODE_FN)
    (tmp_path / "run.json").write_text(json.dumps({"fixed": {"episode_fn": "devigrasp.task:run_episode",
                                                              "max_steps": 150}, "runs": []}))
    info = update_run_json(tmp_path, {"episode_fn": DEFAULT_EPISODE_FN, "max_steps": 150}, {})
    assert info["fixed"]["episode_fn"] == DEFAULT_EPISODE_FN


def test_a_folder_recorded_in_another_checkout_accepts_the_same_shipped_checkpoint(tmp_path):
    """run.json names a shipped checkpoint by its place in the tree, so a committed results
    folder resumes in a clone at another path; a different checkpoint is still refused."""
    from devigrasp.bench.checkpoints import MODELS_DIR
    from devigrasp.bench.store import update_run_json

    name = sorted(p.name for p in MODELS_DIR.glob("*.pt"))[0]
    elsewhere = f"/some/other/clone/assets/models/{name}"
    (tmp_path / "run.json").write_text(json.dumps({"fixed": {"max_steps": 150, "checkpoint[teacher]": elsewhere},
                                                   "runs": []}))
    info = update_run_json(tmp_path, {"max_steps": 150, "checkpoint[teacher]": str(MODELS_DIR / name)}, {})
    assert info["fixed"]["checkpoint[teacher]"] == f"assets/models/{name}"
    mine = tmp_path / name
    mine.write_bytes(b"not the shipped one")
    with pytest.raises(BenchConfigError, match="checkpoint"):
        update_run_json(tmp_path, {"max_steps": 150, "checkpoint[teacher]": str(mine)}, {})


def test_custom_levels_are_validated_and_named_canonically():
    cfg = config(levels="jitter=0.04,clip=0.07; difficult,jitter=0,clip=0;depth=0.3,dropout=0.35,occ_p=0.3,occ_s=0.5,jitter=0.04,clip=0.07")
    assert cfg.levels == ("depth=0,dropout=0,occ_p=0,occ_s=0,jitter=0.04,clip=0.07",
                          "depth=0.3,dropout=0.35,occ_p=0.3,occ_s=0.5,jitter=0,clip=0",
                          "difficult")  # a custom level equal to a named one takes its name
    with pytest.raises(BenchConfigError, match="occ_p"):
        config(levels="jitter=0.04,occlusion=0.3")


def test_the_level_flag_splits_custom_levels_on_semicolons():
    from devigrasp.bench.spec import split_levels

    assert split_levels("none,difficult") == ["none", "difficult"]
    assert split_levels("jitter=0.04,clip=0.07;hard") == ["jitter=0.04,clip=0.07", "hard"]


def test_a_real_two_episode_bench_through_ray_gives_the_process_pools_records(tmp_path):
    """The simulator's own episode function as Ray tasks on a local cluster: the same records
    as the process pool, episode for episode (only the clock differs)."""
    ray = pytest.importorskip("ray")
    cfg = BenchConfig(policies="oracle", levels="none", episodes=2, seeds="0", max_steps=20)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"PYTHONPATH": str(ROOT)}})
    try:
        run_bench(cfg, tmp_path / "ray", ray="auto", quiet=True, report=False)
    finally:
        ray.shutdown()
    run_bench(cfg, tmp_path / "pool", workers=2, quiet=True, report=False)

    def outcome(records):
        return {k: {f: v for f, v in r.items() if f not in ("timings", "extra")} for k, r in comparable(records).items()}

    ray_records, pool_records = read_records(tmp_path / "ray"), read_records(tmp_path / "pool")
    assert len(ray_records) == 2 and not any(r["error"] for r in ray_records)
    assert outcome(ray_records) == outcome(pool_records)
    assert ({r["key"]: r["extra"]["log"] for r in ray_records}
            == {r["key"]: r["extra"]["log"] for r in pool_records})
    assert all(r["steps"] == 20 and r["phase_steps"] for r in ray_records)  # real episodes ran
