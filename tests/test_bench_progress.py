"""The bench's progress output: running SR of the cells in flight; plain lines off a terminal."""

from __future__ import annotations

import io

from devigrasp.bench import BenchConfig, run_bench
from devigrasp.bench.progress import Progress, cell_of

FAKE = "bench_fakes:fake_episode"


def rec(policy, level, success, terrain="flat"):
    return {"policy": policy, "level": level, "terrain": terrain, "objects": "seen", "motion": "static",
            "success": success, "error": False}


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_plain_lines_every_n_episodes_or_every_30_s_with_the_cells_running_sr():
    stream, clock = io.StringIO(), Clock()
    cells = [cell_of(rec("thm", "difficult", True))] * 4 + [cell_of(rec("raw", "difficult", True))] * 4
    done = [rec("thm", "difficult", True)]                                  # from an earlier run: counted
    bar = Progress(7, cells, done, stream=stream, every_n=3, every_s=30.0, clock=clock)
    outcomes = [("thm", True), ("thm", False), ("thm", True), ("raw", False), ("raw", True), ("raw", True), ("raw", True)]
    for i, (policy, ok) in enumerate(outcomes):
        clock.t += 2.0 if i != 4 else 40.0                                  # the fifth episode takes 40 s
        bar.add(rec(policy, "difficult", ok))
    bar.close()
    assert stream.getvalue().splitlines() == [
        "bench 3/7 episodes (43%) in 0:06, ETA 0:08 | SR 75.0% | thm/difficult 4/4 SR 75.0",
        "bench 5/7 episodes (71%) in 0:48, ETA 0:19 | SR 66.7% | raw/difficult 2/4 SR 50.0, thm/difficult 4/4 SR 75.0",
        "bench 7/7 episodes (100%) in 0:52 | SR 75.0% | raw/difficult 4/4 SR 75.0, thm/difficult 4/4 SR 75.0",
    ]
    assert "\r" not in stream.getvalue()


def test_cell_labels_name_the_fields_that_vary_and_at_most_three_cells():
    stream = io.StringIO()
    cells = [cell_of({**rec(p, "hard", True, terrain=t), "objects": "unseen"}) for p in "abcd" for t in ("flat", "rough")]
    bar = Progress(8, cells, stream=stream, every_n=100)
    for p in "abcd":
        bar.add({**rec(p, "hard", p != "b", terrain="rough"), "objects": "unseen"})
    bar.close()
    assert stream.getvalue().splitlines() == [
        "bench 4/8 episodes (50%) in 0:00, ETA 0:00 | SR 75.0% | d/hard/rough 1/1 SR 100.0, c/hard/rough 1/1 SR 100.0, "
        "b/hard/rough 1/1 SR 0.0"]


def test_quiet_prints_nothing():
    stream = io.StringIO()
    bar = Progress(2, [cell_of(rec("a", "easy", True))] * 2, quiet=True, stream=stream, every_n=1)
    bar.add(rec("a", "easy", True))
    bar.close()
    assert stream.getvalue() == ""


def test_a_bench_on_a_non_tty_stderr_prints_plain_periodic_lines(tmp_path, capsys):
    cfg = BenchConfig(policies="raw,thm", levels="easy", episodes=20, seeds="0", episode_fn=FAKE)
    run_bench(cfg, tmp_path, quiet=False, report=False)
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("bench ")]
    assert "\r" not in err
    assert [line.split(" episodes")[0] for line in lines] == [f"bench {n}/40" for n in range(2, 41, 2)]
    final = {c.split(" SR ")[0]: float(c.split(" SR ")[1]) for c in lines[-1].split(" | ")[-1].split(", ")}
    from devigrasp.bench import read_records

    records = read_records(tmp_path)
    assert final == {f"{p}/easy 20/20": 100 * sum(r["success"] for r in records if r["policy"] == p) / 20
                     for p in ("thm", "raw")} and list(final)[0].startswith("thm")


def test_a_terminal_gets_a_redrawn_bar_whose_postfix_names_the_cells():
    class Tty(io.StringIO):
        def isatty(self):
            return True

    stream = Tty()
    bar = Progress(4, [cell_of(rec("thm", "difficult", True))] * 4, stream=stream, every_n=1)
    bar.add(rec("thm", "difficult", True))
    bar.add(rec("thm", "difficult", False))
    bar.close()
    text = stream.getvalue()
    assert "\r" in text and "bench:" in text and "episodes (" not in text  # tqdm's bar, not the plain lines
    assert "SR 50.0% | thm/difficult 2/4 SR 50.0" in text


def test_records_written_before_the_motion_field_count_in_their_static_cell():
    stream = io.StringIO()
    old = {k: v for k, v in rec("thm", "easy", True).items() if k != "motion"}
    bar = Progress(1, [cell_of(rec("thm", "easy", True))] * 2, [old], stream=stream, every_n=1)
    bar.add(rec("thm", "easy", False))
    bar.close()
    assert stream.getvalue().endswith("| SR 50.0% | thm/easy 2/2 SR 50.0\n")
