"""perception.evaluate, perception.bench and the example run short and report sensibly."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from perception import bench, evaluate

ROOT = Path(__file__).resolve().parents[1]


def test_evaluate_cli_writes_json_and_markdown(tmp_path, capsys):
    out = tmp_path / "eval.json"
    assert evaluate.main(["--episodes", "1", "--steps", "20", "--levels", "none,hard", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "| level | estimator |" in text and "| hard | thm |" in text
    data = json.loads(out.read_text())
    assert len(data["rows"]) == 2 * 4
    for r in data["rows"]:
        assert {"estimator", "level", "rmse_m", "p95_err_m", "valid_frac"} <= set(r)
    none_raw = next(r for r in data["rows"] if r["level"] == "none" and r["estimator"] == "raw")
    assert none_raw["rmse_m"] < 0.005  # no degradation: back-projection error only, mm


def test_bench_entries_are_named_medians():
    res = bench.run_benchmarks(repeats=30)
    for key in ("degrade", "describe", "memory", "view_pipeline"):
        assert f"perception.{key}_us" in res
    for name in ("raw", "ema", "kalman", "thm"):
        assert f"perception.estimator.{name}_us" in res
    assert all(k.startswith("perception.") and 0 < v < 1e5 for k, v in res.items())


def test_example_runs_short():
    script = ROOT / "examples" / "perception_on_your_robot.py"
    out = subprocess.run([sys.executable, str(script), "--steps", "5"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "RMSE" in out.stdout


def test_example_runs_short_with_the_objects_model():
    script = ROOT / "examples" / "perception_on_your_robot.py"
    out = subprocess.run([sys.executable, str(script), "--steps", "8", "--model", "--level", "none"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    rmse_mm = float(out.stdout.split("RMSE ")[1].split(" mm")[0])
    assert "model pose fits" in out.stdout and rmse_mm < 5.0, out.stdout
