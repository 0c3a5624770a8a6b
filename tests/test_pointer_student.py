"""The pointer student (``learning.student``, ``StudentConfig.pointer``): its visual memory feeds
the pointer teacher's machinery over candidates at an estimated pose. Hand-computed values for
the label mapping, the warm start from a teacher (the untrained student acts as the teacher),
the sequence loss's masking, the policy's memory across steps, and a few steps of training on
the real env through the bench's path."""

import json
import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from learning.features import N_S, N_XI_STUDENT, TOKEN_DIM, candidate_pose, nearest_candidate  # noqa: E402
from learning.student import StudentConfig, StudentNet, init_pointer_from_teacher  # noqa: E402
from learning.teacher import TeacherConfig, TeacherNet  # noqa: E402

SMALL = {"d": 8, "d_g": 8, "d_o": 4, "hidden": [16], "n_grasps": 4, "lift_head": True}


def _row(p, approach, closing):
    g = np.zeros(14, np.float32)
    g[0:3], g[3:6], g[6:9] = p, approach, closing
    return g


def _student(variant="tma", **kw):
    return StudentNet(StudentConfig(variant=variant, d_view=8, d_model=8, hidden=6, pointer=dict(SMALL), **kw))


def _teacher_obs(B, n=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    G = torch.randn(B, n, 14, generator=g)
    G[..., 3:6] = torch.nn.functional.normalize(G[..., 3:6], dim=-1)
    return {"f_o": torch.randn(B, 16, generator=g), "s": torch.randn(B, N_S, generator=g),
            "e": torch.randn(B, 9, generator=g), "xi": torch.randn(B, 11, generator=g), "G": G,
            "G_mask": torch.ones(B, n)}


def _student_obs(B, T, L=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    n_tok = 2 * L + 2
    return {"held": torch.randint(0, 255, (B, T, 2, 54, 96), generator=g, dtype=torch.uint8),
            "tokens": torch.randn(B, T, n_tok, TOKEN_DIM, generator=g),
            "token_valid": torch.ones(B, T, n_tok, dtype=torch.bool),
            "token_tau": torch.randn(B, T, n_tok, 3, generator=g),
            "s": torch.randn(B, T, N_S, generator=g), "xi": torch.randn(B, T, N_XI_STUDENT, generator=g)}


def test_nearest_candidate_hand_computed():
    down, x = np.array([0.0, 0.0, -1.0]), np.array([1.0, 0.0, 0.0])
    y = np.array([0.0, 1.0, 0.0])
    G = np.stack([_row([0.0, 0.0, 0.0], down, x), _row([0.03, 0.0, 0.0], down, x),
                  _row([0.0, 0.0, 0.0], down, y), _row([0.001, 0.0, 0.0], x, y)])
    target = candidate_pose(G[0])
    target[:3, 3] = [0.02, 0.0, 0.0]
    # row 0: 2 cm; row 1: 1 cm; row 2: 2 cm + 0.05 * pi/2 (a quarter turn); row 3: beyond 0.6 rad
    assert nearest_candidate(G, np.ones(4), target) == 1
    assert nearest_candidate(G, np.array([1, 0, 1, 1]), target) == 0
    assert nearest_candidate(G, np.array([0, 0, 1, 1]), target, max_angle=math.pi / 2 + 1e-6) == 2
    assert nearest_candidate(G, np.array([0, 0, 0, 1]), target) == -1
    assert nearest_candidate(G, np.zeros(4), target) == -1


def test_warm_start_makes_the_untrained_student_the_teacher():
    torch.manual_seed(0)
    teacher = TeacherNet(TeacherConfig.from_dict({**SMALL, "head": "pointer"})).eval()
    student = _student().eval()
    init_pointer_from_teacher(student, teacher)
    obs = _teacher_obs(5)
    anchor = torch.randn(5, 9)
    prev = torch.tensor([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 0.0], [1.0, 0.0]])
    with torch.no_grad():
        ref = teacher.pointer(obs, prev=prev, anchor=anchor)
        for z in (torch.zeros(5, 6), 10 * torch.randn(5, 6)):
            out = student.pointer_net.pointer({**obs, "z": z}, prev=prev, anchor=anchor)
            for k in ("u", "logits", "offset_pre", "offset_grasp", "gate", "stage", "rest", "lift_p", "lift_r6"):
                assert torch.allclose(out[k], ref[k], atol=1e-6), k
            assert torch.allclose(student.pointer_net.value({**obs, "z": z}), teacher.value(obs), atol=1e-6)
    other = TeacherNet(TeacherConfig.from_dict({**SMALL, "head": "pointer", "lift_head": False}))
    with pytest.raises(ValueError, match="lift_head"):
        init_pointer_from_teacher(student, other)


def test_pointer_student_config_round_trip_and_errors(tmp_path):
    from learning import checkpoint as ckpt

    net = _student()
    assert net.head is None and net.pointer_net.config.d_extra == 6
    with pytest.raises(ValueError, match="no direct head"):
        net(_student_obs(1, 2))
    path = ckpt.save(tmp_path / "s.pt", "student", net)
    back, doc = ckpt.load(path, "student")
    assert doc["config"]["pointer"]["head"] == "pointer" and "d_extra" not in doc["config"]["pointer"]
    for a, b in zip(net.state_dict().values(), back.state_dict().values()):
        assert torch.equal(a, b)
    with pytest.raises(ValueError, match="pooling"):
        StudentConfig(pointer={"pooling": "mean"})
    with pytest.raises(ValueError, match="dict"):
        StudentConfig(pointer=[1, 2])


def _episode(T, est_on, rng):
    n = SMALL["n_grasps"]
    G = rng.normal(size=(T, n, 14)).astype(np.float32)
    G[..., 3:6] /= np.linalg.norm(G[..., 3:6], axis=-1, keepdims=True)
    return {"img": rng.integers(0, 255, (T, 2, 54, 96)).astype(np.uint8), "held_age": np.zeros((T, 2), np.int64),
            "tokens": rng.normal(size=(T, 10, TOKEN_DIM)).astype(np.float32),
            "token_valid": np.ones((T, 10), bool), "token_tau": rng.normal(size=(T, 10, 3)).astype(np.float32),
            "s": rng.normal(size=(T, N_S)).astype(np.float32),
            "xi": rng.normal(size=(T, N_XI_STUDENT)).astype(np.float32),
            "label": rng.uniform(-1, 1, (T, 9)).astype(np.float32), "est_on": np.asarray(est_on, np.float32),
            "f_o": rng.normal(size=(T, 16)).astype(np.float32), "e": rng.normal(size=(T, 9)).astype(np.float32),
            "txi": rng.normal(size=(T, 11)).astype(np.float32), "G": G, "G_mask": np.ones((T, n), np.float32),
            "ptr_index": rng.integers(-1, n, T).astype(np.int64), "ptr_offset": np.zeros((T, 3), np.float32),
            "ptr_stage": rng.integers(0, 2, T).astype(np.float32), "ptr_free": np.zeros((T, 9), np.float32),
            "ptr_pair": rng.normal(scale=0.02, size=(T, 6)).astype(np.float32),
            "ptr_pair_valid": np.ones((T, 2), np.float32), "lift_anchor": rng.normal(size=(T, 9)).astype(np.float32),
            "lift_target": rng.normal(scale=0.02, size=(T, 9)).astype(np.float32),
            "lift_valid": rng.integers(0, 2, T).astype(np.float32)}


@pytest.mark.parametrize("variant", ["cnn", "thm", "tma"])
def test_sequence_loss_trains_only_the_estimated_steps_and_reaches_the_memory(variant):
    from learning.dagger import Aggregate, train_pointer_student

    rng = np.random.default_rng(0)
    torch.manual_seed(0)
    net = _student(variant)
    # no step with an estimate: nothing to train on, nothing changes
    data = Aggregate()
    data.extend([_episode(5, np.zeros(5), rng), _episode(3, np.zeros(3), rng)])
    before = {k: v.clone() for k, v in net.state_dict().items()}
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    assert train_pointer_student(net, data, opt, epochs=1, batch_episodes=2, rng=rng) == []
    assert all(torch.equal(before[k], v) for k, v in net.state_dict().items())
    # with estimated steps the loss falls and the gradient reaches the CNN and the GRU
    data = Aggregate()
    data.extend([_episode(6, [0, 0, 1, 1, 1, 1], rng), _episode(4, [0, 1, 1, 1], rng)])
    losses = train_pointer_student(net, data, opt, epochs=30, batch_episodes=2, rng=rng)
    assert len(losses) == 30 and np.mean(losses[-3:]) < 0.5 * np.mean(losses[:3])
    for name in ("cnn.0.net.0.weight", "gru.weight_ih_l0"):
        assert not torch.equal(before[name], net.state_dict()[name]), name
    bad = Aggregate()
    ep = _episode(3, np.ones(3), rng)
    del ep["txi"]
    bad.add(ep)
    with pytest.raises(ValueError, match="txi"):
        train_pointer_student(net, bad, opt, rng=rng)


@pytest.mark.parametrize("variant", ["cnn", "thm", "tma"])
def test_policy_memory_runs_across_steps_and_resets(variant):
    from types import SimpleNamespace

    from learning.policies import PointerStudentPolicy

    net = _student(variant)
    pol = PointerStudentPolicy(net)
    assert pol.needs_estimate == "thm" and pol.name == f"student-ga-{variant}"
    obs = SimpleNamespace(step=0, views={}, base_pose_world=np.eye(4), base_velocity=np.zeros(6), gripper_q=0.0,
                          gripper_holding=False, ee_goal=np.zeros(6))
    z0 = pol.observe(obs)
    z1 = pol.observe(SimpleNamespace(**{**vars(obs), "step": 1}))
    assert z0.shape == (6,) and not np.allclose(z0, z1), "the GRU carries its state from step to step"
    pol.reset(obs, grasps=SimpleNamespace(widths=np.zeros(0), poses=np.zeros((0, 4, 4)), scores=np.zeros(0)),
              object_size=np.full(3, 0.05))
    assert pol.h is None and pol.last_student_features is None
    assert np.allclose(pol.observe(obs), z0, atol=1e-6), "after reset the first step repeats"


def test_pointer_student_trains_from_the_shipped_teacher_then_runs_on_the_bench_path(tmp_path, monkeypatch):
    """One DAgger iteration of 2 short episodes at difficult, the pointer part started from
    the shipped teacher; the checkpoint then runs behind the estimator as ``--policy student``."""
    from devigrasp.cli import main
    from devigrasp.bench.episode import get_task, make_policy, run_task_episode
    from devigrasp.policies.estimated import EstimatedPosePolicy

    monkeypatch.chdir(tmp_path)
    cfg = {"kind": "student", "level": "difficult", "max_steps": 10,
           "pointer_init": "assets/models/teacher_pointer_lift_ppo.pt",
           "model": {"variant": "tma", "hidden": 8, "d_view": 8, "d_model": 8, "pointer": {}},
           "dagger": {"iterations": 1, "episodes": 2, "beta0": 0.5, "epochs": 1, "batch": 2}}
    (tmp_path / "c.json").write_text(json.dumps(cfg))
    assert main(["train", "student", "--config", "c.json", "--out", "out", "--no-progress"]) == 0
    doc = json.loads((tmp_path / "out" / "student.json").read_text())
    assert doc["config"]["pointer"]["lift_head"] is True, "the pointer part took the teacher's config"
    from devigrasp.training.trainer import load_episodes

    eps = load_episodes(tmp_path / "out" / "data" / "iter_000.npz")
    assert len(eps) == 2 and all(len(e["label"]) == 10 for e in eps)
    for e in eps:
        on = e["est_on"] > 0.5
        assert not e["G_mask"][~on].any(), "no candidates before a first estimate"
        assert (e["ptr_index"][~on] == -1).all()
        assert "ptr_prev" in e, "the learner ran (beta 1/2): its own memory is recorded"

    task = get_task("flat", "difficult", "mug_classic_090", max_steps=12)
    policy = make_policy("student", str(tmp_path / "out" / "student.pt"))
    assert isinstance(policy, EstimatedPosePolicy) and policy.hold == "always" and policy.name == "student-ga-tma"
    outcome = run_task_episode(task, policy, seed=1, max_steps=12)
    assert outcome.actions.shape == (12, 9) and abs(outcome.actions).max() <= 1
    assert policy.held is not None and policy.inner.h is not None


def test_config_validation_names_the_choices():
    from devigrasp.training.config import TrainConfig

    with pytest.raises(ValueError, match="oracle, teacher, raw, ema, kalman, thm"):
        TrainConfig.from_dict({"kind": "student", "labeler": "lidar"})
    with pytest.raises(ValueError, match="'kalman' labels a pointer student"):
        TrainConfig.from_dict({"kind": "student", "labeler": "kalman"})
    with pytest.raises(ValueError, match="model.estimator is 'thm'"):
        TrainConfig.from_dict({"kind": "student", "labeler": "raw", "model": {"pointer": {}, "estimator": "thm"}})
    with pytest.raises(ValueError, match="valid: raw, ema, kalman, thm"):
        StudentConfig(pointer={}, estimator="lidar")
    with pytest.raises(ValueError, match="valid: inner, estimator, approach"):
        StudentConfig(pointer={}, free_arm="legs")
    with pytest.raises(ValueError, match="needs a pointer student"):
        StudentConfig(free_arm="approach")
    from learning.policies import PointerStudentPolicy

    assert PointerStudentPolicy(_student(free_arm="approach")).free_arm == "approach"
    assert PointerStudentPolicy(_student()).free_arm == "inner"
    with pytest.raises(ValueError, match="pointer student"):
        TrainConfig.from_dict({"kind": "student", "labeler": "thm", "model": {"variant": "tma"}})
    with pytest.raises(ValueError, match="pointer_init"):
        TrainConfig.from_dict({"kind": "teacher", "pointer_init": "assets/models/teacher_pointer_lift_ppo.pt"})
    with pytest.raises(ValueError, match="model.pointer"):
        TrainConfig.from_dict({"kind": "student", "pointer_init": "assets/models/teacher_pointer_lift_ppo.pt",
                               "model": {"variant": "tma"}})
    ok = TrainConfig.from_dict({"kind": "student", "labeler": "thm", "model": {"pointer": {}}})
    assert ok.labeler == "thm" and ok.model["estimator"] == "thm", "the labeler's estimator is the student's"
    raw = TrainConfig.from_dict({"kind": "student", "labeler": "raw", "model": {"pointer": {}}})
    assert StudentConfig.from_dict(raw.model).estimator == "raw"


def test_bench_names_tell_the_pointer_student_from_the_direct_head(tmp_path):
    from learning import checkpoint as ckpt
    from learning.policies import PointerStudentPolicy, StudentPolicy, load_policy

    ckpt.save(tmp_path / "ga.pt", "student",
              StudentNet(StudentConfig(variant="cnn", d_view=8, hidden=6, pointer=dict(SMALL), estimator="raw")))
    ckpt.save(tmp_path / "plain.pt", "student", StudentNet(StudentConfig(variant="cnn", d_view=8, hidden=6)))
    ga = load_policy("student-ga-cnn", tmp_path / "ga.pt")
    assert isinstance(ga, PointerStudentPolicy) and ga.name == "student-ga-cnn" and ga.needs_estimate == "raw"
    assert load_policy("student", tmp_path / "ga.pt").name == "student-ga-cnn"
    assert isinstance(load_policy("student-cnn", tmp_path / "plain.pt"), StudentPolicy)
    with pytest.raises(ValueError, match="holds a student-ga-cnn: use --policy student-ga-cnn"):
        load_policy("student-cnn", tmp_path / "ga.pt")
    with pytest.raises(ValueError, match="holds a student-cnn"):
        load_policy("student-ga-cnn", tmp_path / "plain.pt")
