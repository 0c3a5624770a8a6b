"""Smoke: ``devigrasp train teacher|student`` for a few steps on the real env, then the
checkpoints drive ``devigrasp.bench.episode.run_task_episode`` through ``make_policy`` (the bench's
path), and ``--resume`` continues a finished run without redoing it."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

pytest.importorskip("torch")


def _train(tmp_path, kind, cfg, name):
    from devigrasp.cli import main

    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps(cfg))
    out = tmp_path / name
    assert main(["train", kind, "--config", str(path), "--out", str(out), "--no-progress"]) == 0
    return out


def test_train_teacher_and_student_few_steps_then_bench_path(tmp_path):
    from devigrasp.bench.episode import get_task, make_policy, run_task_episode

    teacher = {"kind": "teacher", "max_steps": 6, "model": {"hidden": [32], "d": 16, "d_g": 16, "d_o": 8},
               "dagger": {"iterations": 2, "episodes": 1, "epochs": 1, "batch": 4},
               "ppo": {"iterations": 1, "steps_per_worker": 8, "critic_warmup": 0, "minibatches": 2}}
    out_t = _train(tmp_path, "teacher", teacher, "teacher")
    rows = list(csv.DictReader((out_t / "log.csv").open()))
    assert [r["phase"] for r in rows] == ["dagger", "dagger", "ppo"]
    assert (out_t / "curves.png").stat().st_size > 0
    meta = json.loads((out_t / "teacher.json").read_text())["meta"]
    assert meta["ppo_updates"] == 1 and meta["env_steps"] == 6 + 6 + 8 and "devigrasp train" in meta["command"]

    student = {"kind": "student", "level": "difficult", "max_steps": 5, "labeler": "teacher",
               "teacher_checkpoint": str(out_t / "teacher.pt"), "model": {"variant": "tma", "hidden": 16},
               "dagger": {"iterations": 2, "episodes": 1, "epochs": 1, "batch": 1}}
    out_s = _train(tmp_path, "student", student, "student")
    assert len(list(csv.DictReader((out_s / "log.csv").open()))) == 2

    task = get_task("flat", "difficult", "mug_classic_090", max_steps=3)
    for name, path in (("teacher", out_t / "teacher.pt"), ("student-tma", out_s / "student.pt")):
        outcome = run_task_episode(task, make_policy(name, str(path)), seed=1, max_steps=3)
        assert outcome.actions.shape == (3, 9) and abs(outcome.actions).max() <= 1

    # a finished run resumes to nothing new; a second run in the same folder needs --resume
    from devigrasp.cli import main

    cfg_path = tmp_path / "student.json"
    assert main(["train", "student", "--config", str(cfg_path), "--out", str(out_s), "--resume", "--no-progress"]) == 0
    assert len(list(csv.DictReader((out_s / "log.csv").open()))) == 2
    assert main(["train", "student", "--config", str(cfg_path), "--out", str(out_s), "--no-progress"]) == 2


def test_shipped_configs_load():
    from pathlib import Path

    from devigrasp.training.config import load_config, resolve_checkpoint

    paths = sorted((Path(__file__).resolve().parents[1] / "configs" / "learning").glob("*.json"))
    assert len(paths) >= 4
    for p in paths:
        if p.name.startswith("tma_"):  # devigrasp train tma reads its own kind (learning.tma_train)
            from learning.tma_train import TmaTrainConfig

            TmaTrainConfig.load(p)
            continue
        cfg = load_config(p, p.name.split("_")[0])
        if cfg.init_checkpoint:  # fine-tunes a shipped checkpoint
            assert resolve_checkpoint(cfg.init_checkpoint).exists() and cfg.ppo.iterations >= 1
        else:
            assert cfg.dagger.iterations >= 1


def test_ppo_fine_tunes_the_shipped_pointer_teachers_decisions(tmp_path, monkeypatch):
    """The shipped config's path (init_checkpoint, no DAgger, DecisionPPO) for two updates of
    12 steps; the anchor starts at 0 and the checkpoint stays a pointer teacher the bench runs."""
    from devigrasp.bench.episode import get_task, make_policy, run_task_episode

    monkeypatch.chdir(tmp_path)  # the shipped checkpoint is found from the repository's root
    cfg = {"kind": "teacher", "max_steps": 8, "init_checkpoint": "assets/models/teacher_pointer_lift.pt",
           "dagger": {"iterations": 0},
           "ppo": {"iterations": 2, "steps_per_worker": 12, "critic_warmup": 1, "minibatches": 2}}
    out = _train(tmp_path, "teacher", cfg, "ppo")
    rows = list(csv.DictReader((out / "log.csv").open()))
    assert [r["phase"] for r in rows] == ["ppo", "ppo"] and rows[-1]["env_steps"] == "24"
    assert float(rows[0]["loss"]) == 0.0, "the critic-only update leaves the actor where it started"
    assert (out / "ppo_ref.pt").exists()
    meta = json.loads((out / "teacher.json").read_text())
    assert meta["config"]["head"] == "pointer" and meta["meta"]["ppo_updates"] == 2
    task = get_task("flat", "none", "mug_classic_090", max_steps=3)
    outcome = run_task_episode(task, make_policy("teacher", str(out / "teacher.pt")), seed=1, max_steps=3)
    assert outcome.actions.shape == (3, 9)

    # the finished run, resumed with more updates asked for, goes on from where it stopped
    from devigrasp.cli import main

    cfg["ppo"]["iterations"] = 3
    (tmp_path / "ppo.json").write_text(json.dumps(cfg))
    assert main(["train", "teacher", "--config", str(tmp_path / "ppo.json"), "--out", str(out), "--resume",
                 "--no-progress"]) == 0
    rows = list(csv.DictReader((out / "log.csv").open()))
    assert [r["iteration"] for r in rows] == ["1", "2", "3"] and rows[-1]["env_steps"] == "36"


def test_dagger_rollout_records_the_learners_own_pointer_memory():
    """The pointer head's ``prev`` input in a DAgger rollout is the learner's own previous gate
    and stage (here a learner whose gate never opens: zeros while the oracle's labels point),
    and the expert's previous labels when no learner runs."""
    import numpy as np
    import torch

    from devigrasp.training.config import TrainConfig

    from devigrasp.training.rollouts import Worker, _state_bytes
    from learning import checkpoint as ckpt
    from learning.dagger import previous_pointer

    model = {"head": "pointer", "hidden": [16], "d": 8, "d_g": 8, "d_o": 4}
    cfg = TrainConfig.from_dict({"kind": "teacher", "max_steps": 40, "model": model,
                                 "dagger": {"iterations": 1, "episodes": 1}, "ppo": {"iterations": 0}})
    net = ckpt.build("teacher", model)
    with torch.no_grad():
        net.pointer_head[-1].bias[6] = -50.0                     # the gate never opens
    worker = Worker(cfg)
    shut = worker.episode(3, "box_cube_050", beta=0.99, learner=_state_bytes(net), model_cfg=model)["episode"]
    assert (shut["ptr_index"] >= 0).any(), "the oracle reached its pre-grasp within 40 steps"
    assert not shut["ptr_prev"].any()
    alone = worker.episode(3, "box_cube_050", beta=1.0, learner=None, model_cfg=model)["episode"]
    on = (alone["ptr_index"] >= 0).astype(np.float32)
    assert "ptr_prev" not in alone, "no learner: the memory comes from the labels"
    assert on.any() and np.array_equal(previous_pointer(alone)[1:, 0], on[:-1])
    # both stages' offsets are labelled wherever the expert points; the stage's own is ptr_offset
    pointed = on > 0
    assert alone["ptr_pair_valid"][pointed].all() and not alone["ptr_pair_valid"][~pointed].any()
    own = np.where(alone["ptr_stage"][pointed, None] > 0.5, alone["ptr_pair"][pointed, 3:], alone["ptr_pair"][pointed, :3])
    assert np.allclose(own, alone["ptr_offset"][pointed], atol=1e-6)
    assert np.all(alone["ptr_pair"][pointed, 0] < -0.05), "the pre-grasp stands back along the approach"
    assert np.array_equal(previous_pointer(alone)[1:, 1], on[:-1] * alone["ptr_stage"][:-1])


def test_dagger_lift_labels_are_the_experts_waypoint_in_its_grasps_frame():
    """``lift_anchor`` is the expert's grasp pose and ``lift_target`` its lift waypoint in that
    pose's frame, both seen from the current arm base; zeros (and ``lift_valid`` 0) outside
    the expert's lift."""
    from types import SimpleNamespace

    import numpy as np

    from devigrasp.training.rollouts import Worker
    from learning.features import anchor_row, candidate_frame, rotation_from_6d

    T_ab = np.eye(4)
    T_ab[:3, 3] = [1.0, 2.0, 0.5]
    grasp = np.eye(4)
    grasp[:3, :3] = [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]                 # approach down
    grasp[:3, 3] = [1.5, 2.0, 0.5]
    up = grasp.copy()
    up[2, 3] += 0.03
    lab = Worker._lift_label(SimpleNamespace(arm_base_world=T_ab), (grasp, up))
    assert lab["lift_valid"] == 1.0
    assert np.allclose(lab["lift_anchor"], anchor_row(np.linalg.inv(T_ab) @ grasp))
    assert np.allclose(lab["lift_target"][:3], [-0.03, 0.0, 0.0], atol=1e-7), "3 cm back along the approach"
    R, p = candidate_frame(lab["lift_anchor"])
    assert np.allclose(R @ rotation_from_6d(lab["lift_target"][3:]), grasp[:3, :3], atol=1e-6)
    none = Worker._lift_label(SimpleNamespace(arm_base_world=T_ab), None)
    assert none["lift_valid"] == 0.0 and not none["lift_anchor"].any() and not none["lift_target"].any()


def test_the_shipped_teacher_runs_on_the_thm_estimate():
    """``--policy teacher-thm`` through the bench's path: the teacher network on the thm
    estimate at level difficult, the classical policy driving until a first estimate."""
    from devigrasp.bench.checkpoints import default_checkpoint
    from devigrasp.bench.episode import get_task, make_policy, run_task_episode

    task = get_task("flat", "difficult", "mug_classic_090", max_steps=12)
    policy = make_policy("teacher-thm", str(default_checkpoint("teacher-thm")))
    outcome = run_task_episode(task, policy, seed=1, max_steps=12)
    assert outcome.actions.shape == (12, 9) and abs(outcome.actions).max() <= 1
    assert policy.held is not None and policy.classical_steps < 12, (policy.classical_steps, policy.log)
    position, _ = task.world.object_pose()
    assert np.linalg.norm(policy.held[:2, 3] - np.asarray(position)[:2]) < 0.1  # an estimate of this object
