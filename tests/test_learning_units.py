"""learning/: hand-computed checks on tiny dummy inputs (no simulator), as rsl_rl tests GAE
and its runner: attention masking, TMA masking, GRU reset, GAE, the PPO loss, DAgger
aggregation, checkpoints, seeded determinism, and the duck-typed features."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from learning import checkpoint as ckpt
from learning.dagger import (
    Aggregate,
    beta_schedule,
    held_images,
    masked_mse,
    mix,
    pad_episodes,
)
from learning.features import (
    TOKEN_DIM,
    StudentFeaturizer,
    TeacherFeaturizer,
    grasp_candidates,
    quantize_view,
    table_face_distance,
)
from learning.ppo import PPO, PPOConfig, gae, ppo_loss
from learning.student import StudentConfig, StudentNet, TemporalMemoryAttention
from learning.teacher import GraspAttention, TeacherConfig, TeacherNet

ROOT = Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------------- grasp attention

def _attention(pooling="attention"):
    att = GraspAttention(d_query_in=2, d_grasp=2, d=2, d_g=2, pooling=pooling)
    with torch.no_grad():
        for W in (att.W_q, att.W_k, att.W_v, att.W_o):
            W.weight.copy_(torch.eye(2))
    return att


def test_grasp_attention_matches_hand_computed_softmax_and_masks_padding():
    att = _attention()
    x = torch.tensor([[1.0, 0.0]])                                  # q = [1, 0]
    G = torch.tensor([[[2.0, 0.0], [0.0, 1.0], [5.0, 5.0]]])        # k = v = g
    mask = torch.tensor([[1.0, 1.0, 0.0]])                          # the third is padding
    z, alpha = att(x, G, mask)
    # logits q·k/√2: 2/√2 = √2 and 0; the masked one is left out
    e = math.exp(math.sqrt(2))
    expected = torch.tensor([[e / (e + 1), 1 / (e + 1), 0.0]])
    assert torch.allclose(alpha, expected, atol=1e-6)
    assert alpha[0, 2].item() == 0.0
    assert torch.allclose(z, expected[:, 0:1] * torch.tensor([[2.0, 0.0]]) + expected[:, 1:2] * torch.tensor([[0.0, 1.0]]))


def test_mean_pooling_is_uniform_over_valid_and_empty_rows_are_zero():
    att = _attention("mean")
    G = torch.randn(2, 4, 2)
    mask = torch.tensor([[1.0, 1.0, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0]])
    z, alpha = att(torch.zeros(2, 2), G, mask)
    assert torch.allclose(alpha[0], torch.tensor([1 / 3, 1 / 3, 0.0, 1 / 3]))
    assert torch.equal(alpha[1], torch.zeros(4)) and torch.isfinite(z).all()
    assert torch.equal(z[1], torch.zeros(2))


def _teacher_batch(B=3, N=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    mask = torch.ones(B, N)
    mask[:, N // 2:] = 0
    return {"f_o": torch.randn(B, 16, generator=g), "s": torch.randn(B, 7, generator=g),
            "e": torch.randn(B, 9, generator=g), "xi": torch.randn(B, 11, generator=g),
            "G": torch.randn(B, N, 14, generator=g), "G_mask": mask}


def test_teacher_shapes_bounds_and_padding_invariance():
    torch.manual_seed(0)
    net = TeacherNet()
    b = _teacher_batch()
    u, alpha = net(b)
    assert u.shape == (3, 9) and alpha.shape == (3, 64)
    assert (u.abs() <= 1).all() and torch.allclose(alpha.sum(-1), torch.ones(3))
    assert (alpha[:, 32:] == 0).all()
    b2 = dict(b, G=b["G"].clone())
    b2["G"][:, 32:] = 1e3  # whatever sits in the padding changes nothing
    assert torch.allclose(net(b2)[0], u) and torch.allclose(net.value(b2), net.value(b))


# ------------------------------------------------------------------------------------ TMA

def test_tma_masked_tokens_get_zero_weight_and_do_not_matter():
    torch.manual_seed(0)
    tma = TemporalMemoryAttention(window=4, d_model=16, n_heads=2).eval()
    tokens = torch.randn(2, 10, TOKEN_DIM)
    tau = torch.rand(2, 10, 3)
    valid = torch.ones(2, 10, dtype=torch.bool)
    valid[0, [0, 1, 5]] = False
    valid[1] = False  # nothing valid: only the null token is left
    tau_hat, m, gamma, beta = tma(tokens, valid, tau)
    assert beta.shape == (2, 11)
    assert (beta[0, [0, 1, 5]] == 0).all() and torch.allclose(beta.sum(-1), torch.ones(2))
    assert torch.allclose(beta[1, -1], torch.tensor(1.0)) and torch.allclose(tau_hat[1], torch.zeros(3))
    assert torch.allclose(gamma[0].sum() + beta[0, -1], torch.tensor(1.0), atol=1e-6)
    t2, tau2 = tokens.clone(), tau.clone()
    t2[0, [0, 1, 5]] = 99.0
    tau2[0, [0, 1, 5]] = 99.0
    out2 = tma(t2, valid, tau2)
    assert torch.allclose(out2[0][0], tau_hat[0], atol=1e-5) and torch.allclose(out2[1][0], m[0], atol=1e-5)


def _student_batch(B=2, T=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    img = torch.randint(0, 256, (B, T, 2, 54, 96), generator=g, dtype=torch.uint8)
    return {"img": img, "held": img.clone(), "tokens": torch.randn(B, T, 10, TOKEN_DIM, generator=g),
            "token_valid": torch.rand(B, T, 10, generator=g) > 0.3, "token_tau": torch.rand(B, T, 10, 3, generator=g),
            "s": torch.randn(B, T, 7, generator=g), "xi": torch.randn(B, T, 10, generator=g)}


@pytest.mark.parametrize("variant", ["cnn", "thm", "tma"])
def test_student_variants_shapes_and_stepwise_equals_sequence(variant):
    torch.manual_seed(0)
    net = StudentNet(StudentConfig(variant=variant)).eval()
    b = _student_batch()
    with torch.no_grad():
        u, h = net(b)
        assert u.shape == (2, 5, 9) and h.shape == (1, 2, 128) and (u.abs() <= 1).all()
        hs = None
        for t in range(5):
            ut, hs = net.step({k: v[:, t] for k, v in b.items()}, hs)
            assert torch.allclose(ut, u[:, t], atol=1e-5)


def test_gru_state_reset_at_episode_boundaries():
    torch.manual_seed(0)
    net = StudentNet(StudentConfig(variant="tma")).eval()
    a, b = _student_batch(B=1, T=4, seed=1), _student_batch(B=1, T=3, seed=2)
    with torch.no_grad():
        fresh, _ = net(b)
        h = None
        for t in range(4):
            _, h = net.step({k: v[:, t] for k, v in a.items()}, h)
        assert h.abs().sum() > 0
        outs = []
        for t in range(3):
            ut, h = net.step({k: v[:, t] for k, v in b.items()}, h, reset=torch.tensor([t == 0]))
            outs.append(ut)
        assert torch.allclose(torch.stack(outs, 1), fresh, atol=1e-5)
        # without the reset the carried state changes the action
        h2 = None
        for t in range(4):
            _, h2 = net.step({k: v[:, t] for k, v in a.items()}, h2)
        u_carry, _ = net.step({k: v[:, 0] for k, v in b.items()}, h2)
        assert not torch.allclose(u_carry, fresh[:, 0], atol=1e-4)


# ------------------------------------------------------------------------------ GAE / PPO

def test_gae_hand_computed_with_episode_end_and_timeout_bootstrap():
    gamma, lam = 0.5, 0.5
    r = np.array([1.0, 2.0, 3.0])
    v = np.array([0.5, 1.0, 2.0])
    d = np.array([0.0, 1.0, 0.0])  # the episode ends after step 1
    last = 4.0
    adv, ret = gae(r, v, d, last, gamma, lam)
    d2 = 3 + 0.5 * 4 - 2              # 3.0
    d1 = 2 - 1.0                      # 1.0 (terminal: no bootstrap)
    d0 = 1 + 0.5 * 1.0 - 0.5          # 1.0
    a2, a1 = d2, d1
    a0 = d0 + 0.25 * a1               # 1.25
    assert np.allclose(adv, [a0, a1, a2]) and np.allclose(ret, adv + v)
    # a time-out at step 1 bootstraps r_1 with gamma * V(s_final) = 0.5 * 6
    adv_t, _ = gae(r, v, d, last, gamma, lam, timeouts=[0, 1, 0], timeout_values=[0, 6.0, 0])
    assert np.isclose(adv_t[1], 1.0 + 3.0) and np.isclose(adv_t[0], 1.0 + 0.25 * 4.0)
    # batched (T, E) equals per-column
    A, _ = gae(np.stack([r, r[::-1]], 1), np.stack([v, v], 1), np.stack([d, d], 1), np.array([last, 0.0]), gamma, lam)
    assert np.allclose(A[:, 0], adv)


def test_ppo_loss_hand_computed_clipping():
    old = torch.zeros(2)
    logp = torch.log(torch.tensor([1.5, 1.5]))
    adv = torch.tensor([1.0, -1.0])
    values, old_values, returns = torch.tensor([2.0, 0.0]), torch.tensor([0.0, 0.0]), torch.tensor([2.0, 1.0])
    t = ppo_loss(logp, old, adv, values, old_values, returns, torch.tensor([0.5, 0.5]), clip=0.2, value_clip=0.2,
                 value_coef=0.5, entropy_coef=0.1)
    # surrogate: -mean(min(1.5·1, 1.2·1), min(-1.5, -1.2)) = -mean(1.2, -1.5) = 0.15
    assert torch.isclose(t["surrogate"], torch.tensor(0.15))
    # value: sample 0: max((2-2)², (0.2-2)²) = 3.24; sample 1: max(1, 1) = 1 -> 2.12
    assert torch.isclose(t["value"], torch.tensor(2.12))
    assert torch.isclose(t["loss"], torch.tensor(0.15 + 0.5 * 2.12 - 0.1 * 0.5))
    assert torch.isclose(t["clip_fraction"], torch.tensor(1.0))


def test_ppo_update_raises_the_probability_of_advantaged_actions():
    torch.manual_seed(0)
    net = TeacherNet(TeacherConfig(hidden=(32,), d=8, d_g=8, d_o=8, init_log_std=-0.5))
    b = _teacher_batch(B=16, seed=3)
    with torch.no_grad():
        dist = net.distribution(b)
        a = dist.sample()
        logp = dist.log_prob(a).sum(-1)
        values = net.value(b)
    adv = torch.linspace(-1, 1, 16)
    batch = {"obs": b, "actions": a, "logp": logp, "values": values, "advantages": adv, "returns": values + adv}
    ppo = PPO(net, PPOConfig(learning_rate=1e-3, epochs=4, minibatches=2, critic_warmup=0, bc_coef=0.0),
              torch.Generator().manual_seed(0))
    stats = ppo.update(batch)
    with torch.no_grad():
        new = net.distribution(b).log_prob(a).sum(-1)
    gain = (new - logp)
    assert gain[adv > 0.5].mean() > gain[adv < -0.5].mean()
    assert {"surrogate", "value", "approx_kl", "std"} <= set(stats)


def test_ppo_critic_warmup_leaves_the_actor_alone():
    torch.manual_seed(0)
    net = TeacherNet(TeacherConfig(hidden=(16,), d=8, d_g=8, d_o=8))
    b = _teacher_batch(B=8)
    with torch.no_grad():
        u0, _ = net(b)
        dist = net.distribution(b)
        a = dist.sample()
        v = net.value(b)
    batch = {"obs": b, "actions": a, "logp": dist.log_prob(a).sum(-1), "values": v,
             "advantages": torch.randn(8), "returns": v + 1.0}
    PPO(net, PPOConfig(critic_warmup=1)).update(batch)
    with torch.no_grad():
        assert torch.allclose(net(b)[0], u0) and not torch.allclose(net.value(b), v)


# ---------------------------------------------------------------------------------- DAgger

def _episode(T, value=0.0):
    return {"x": np.full((T, 2), value, np.float32), "label": np.full((T, 9), value, np.float32)}


def test_dagger_aggregation_schedule_and_cap():
    agg = Aggregate(max_steps=10)
    agg.add(_episode(4, 1))
    agg.add(_episode(5, 2))
    assert (len(agg), agg.n_steps) == (2, 9)
    agg.add(_episode(3, 3))  # 12 > 10: the oldest goes
    assert (len(agg), agg.n_steps) == (2, 8) and agg.episodes[0]["x"][0, 0] == 2
    flat = agg.flat(["x", "label"])
    assert flat["x"].shape == (8, 2) and flat["label"][-1, 0] == 3
    with pytest.raises(ValueError):
        agg.add({"x": np.zeros((2, 2)), "label": np.zeros((3, 9))})
    assert [beta_schedule(i, 1.0, 0.5) for i in range(3)] == [1.0, 0.5, 0.25]
    rng = np.random.default_rng(0)
    picks = [mix(np.zeros(9), np.ones(9), 0.25, rng)[0] for _ in range(2000)]
    assert abs(np.mean(picks) - 0.25) < 0.03
    assert mix(np.zeros(9), np.ones(9), 0.0, rng)[0] == 0 and mix(np.zeros(9), np.ones(9), 1.0, rng)[0] == 1


def test_held_images_and_padding():
    img = np.arange(4, dtype=np.uint8)[:, None, None, None] * np.ones((4, 2, 2, 3), np.uint8)
    ages = np.array([[0, -1], [1, 0], [2, 0], [-1, 1]])
    held = held_images(img, ages)
    assert held[1, 0, 0, 0] == 0 and held[2, 0, 0, 0] == 0 and held[3, 0].max() == 0
    assert held[0, 1].max() == 0 and held[3, 1, 0, 0] == 2
    eps = [{"img": img, "held_age": ages, "label": np.ones((4, 9), np.float32)},
           {"img": img[:2], "held_age": ages[:2], "label": np.ones((2, 9), np.float32)}]
    batch, valid = pad_episodes(eps, ["held", "label"])
    assert batch["held"].shape == (2, 4, 2, 2, 3) and valid.tolist() == [[True] * 4, [True, True, False, False]]
    pred = torch.zeros(2, 4, 9)
    assert torch.isclose(masked_mse(pred, batch["label"], valid), torch.tensor(9.0))


# ----------------------------------------------------------------------------- checkpoints

@pytest.mark.parametrize("kind", ["teacher", "student"])
def test_checkpoint_round_trip(tmp_path, kind):
    torch.manual_seed(0)
    net = TeacherNet(TeacherConfig(pooling="mean")) if kind == "teacher" else StudentNet(StudentConfig(variant="thm"))
    path = ckpt.save(tmp_path / "m.pt", kind, net, {"command": "test"})
    assert path.exists() and (tmp_path / "m.json").exists()
    doc = json.loads((tmp_path / "m.json").read_text())
    assert doc["kind"] == kind and doc["meta"]["command"] == "test"
    state = torch.load(path, weights_only=True)  # tensors only
    assert set(state) == set(net.state_dict())
    net2, _ = ckpt.load(tmp_path / "m", kind)
    b = _teacher_batch() if kind == "teacher" else _student_batch()
    with torch.no_grad():
        assert torch.equal(net.eval()(b)[0], net2(b)[0])
    other = "student" if kind == "teacher" else "teacher"
    with pytest.raises(ckpt.CheckpointError):
        ckpt.load(path, other)


def test_load_policy_checks_the_variant(tmp_path):
    from learning.policies import load_policy

    ckpt.save(tmp_path / "s.pt", "student", StudentNet(StudentConfig(variant="cnn")))
    assert load_policy("student-cnn", tmp_path / "s.pt").name == "student-cnn"
    assert load_policy("student", tmp_path / "s.pt").name == "student-cnn"
    with pytest.raises(ValueError, match="holds a student-cnn"):
        load_policy("student-tma", tmp_path / "s.pt")
    with pytest.raises(ValueError):
        load_policy("student", None)


# ---------------------------------------------------------------------------- determinism

def test_seeded_determinism_of_init_and_training():
    from learning.dagger import train_teacher_bc

    def run():
        torch.manual_seed(7)
        net = TeacherNet(TeacherConfig(hidden=(32,)))
        g = np.random.default_rng(1)
        agg = Aggregate()
        for _ in range(2):
            b = _teacher_batch(B=20, seed=int(g.integers(100)))
            ep = {k: v.numpy() for k, v in b.items()}
            ep["label"] = np.tanh(g.normal(size=(20, 9))).astype(np.float32)
            agg.add(ep)
        opt = torch.optim.Adam(net.parameters(), 1e-3)
        losses = train_teacher_bc(net, agg, opt, epochs=3, batch_size=16, rng=np.random.default_rng(0))
        return losses, net(_teacher_batch())[0]

    (l1, u1), (l2, u2) = run(), run()
    assert l1 == l2 and torch.equal(u1, u2)
    assert l1[-1] < l1[0]


# ---------------------------------------------------------------- features on a dummy world

def _frame(view, mask, depth=0.8, step=0):
    from perception import CameraFrame, default_intrinsics

    d = np.where(mask, depth, 0.0).astype(np.float32)
    return CameraFrame(mask.astype(bool), d, default_intrinsics(96, 54), np.eye(4), view=view, time=0.16 * step)


def _dummy_obs(step, forward_visible=True, wrist_visible=True):
    mask = np.zeros((54, 96), bool)
    mask[20:30, 40:52] = True
    empty = np.zeros_like(mask)
    T_ab = np.eye(4)
    T_ab[:3, 3] = [0.0, 0.0, 0.5]
    T_obj = np.eye(4)
    T_obj[:3, 3] = [0.6, 0.1, 0.45]
    T_ee = np.eye(4)
    T_ee[:3, 3] = [0.3, 0.0, 0.2]
    return SimpleNamespace(
        step=step, views={"forward": _frame("forward", mask if forward_visible else empty, step=step),
                          "wrist": _frame("wrist", mask if wrist_visible else empty, 0.4, step)},
        base_pose_world=np.eye(4), arm_base_world=T_ab, ee_pose_arm_base=T_ee, ee_goal=np.zeros(6),
        gripper_q=-0.5, gripper_holding=False, base_velocity=np.array([0.1, 0.0]), object_pose_world=T_obj,
        object_category="mug", table_height=0.4)


def test_grasp_candidates_in_the_arm_base_frame():
    P = np.eye(4)
    P[:3, 3] = [0.0, 0.0, 0.05]
    grasps = SimpleNamespace(poses=P[None], widths=np.array([0.04]), scores=np.array([0.7]))
    G, mask = grasp_candidates(_dummy_obs(0), grasps, n=3)
    assert mask.tolist() == [1, 0, 0]
    assert np.allclose(G[0, :3], [0.6, 0.1, -0.0])       # 0.45 + 0.05 − 0.5
    assert np.allclose(G[0, 3:6], [1, 0, 0]) and np.allclose(G[0, 6:9], [0, 0, 1])
    assert np.isclose(G[0, 9], 0.04) and np.isclose(G[0, 10], 0.7) and np.allclose(G[0, 11:14], [0.3, 0.1, -0.2])
    tf = TeacherFeaturizer(n_grasps=3)
    tf.reset(_dummy_obs(0), grasps, (0.12, 0.09, 0.08))
    f = tf(_dummy_obs(0))
    assert f["f_o"].shape == (16,) and f["f_o"][3 + 4] == 1.0  # mug one-hot
    assert np.isclose(f["xi"][-1], -0.1)                       # table 0.4 − arm base 0.5
    assert f["xi"].shape == (11,)


def test_table_face_distance_along_the_heading():
    """``table_face=True`` appends the arm base's distance to the table's front face along
    its heading (privileged), clipped, ``far`` when unknown or facing away."""
    obs = _dummy_obs(0)                                        # arm base at x = 0, heading +x
    obs.table_front_x = 0.85
    assert table_face_distance(obs) == pytest.approx(0.85)
    c, s_ = math.cos(math.pi / 3), math.sin(math.pi / 3)
    obs.arm_base_world[:2, :2] = [[c, -s_], [s_, c]]           # turned 60°: the ray is twice as long
    assert table_face_distance(obs) == pytest.approx(1.7)
    obs.arm_base_world[:2, :2] = [[-1, 0], [0, -1]]            # facing away
    assert table_face_distance(obs) == 2.0
    obs = _dummy_obs(0)
    assert table_face_distance(obs) == 2.0                     # no table_front_x (nan default)
    obs.table_front_x = -3.0
    assert table_face_distance(obs) == -0.5
    P = np.eye(4)
    grasps = SimpleNamespace(poses=P[None], widths=np.array([0.04]), scores=np.array([0.7]))
    tf = TeacherFeaturizer(n_grasps=3, table_face=True)
    tf.reset(obs, grasps, (0.1, 0.1, 0.1))
    f = tf(obs)
    assert f["xi"].shape == (12,) and f["xi"][-1] == -0.5 and np.isclose(f["xi"][-2], -0.1)
    net = TeacherNet(TeacherConfig(head="pointer", table_face=True))
    out = net.pointer({k: torch.as_tensor(np.asarray(v, np.float32))[None] for k, v in f.items()})
    assert out["u"].shape == (1, 9)
    assert not TeacherConfig.from_dict({"head": "pointer"}).table_face  # checkpoints before it load


def test_quantized_view_and_student_featurizer_hold():
    mask = np.zeros((2, 3), bool)
    mask[0, :2] = True
    depth = np.array([[1.5, 0.0, 2.0], [1.0, 1.0, 1.0]])
    q = quantize_view(mask, depth)
    assert q.tolist() == [[2 + int(0.5 * 253), 1, 0], [0, 0, 0]]
    sf = StudentFeaturizer(window=4, hold=3)
    vis = [True, False, False, False, False]  # forward seen at step 0 only
    outs = [sf(_dummy_obs(t, forward_visible=v)) for t, v in enumerate(vis)]
    ages = [o["held_age"][0] for o in outs]
    assert ages == [0, 1, 2, 3, -1]                     # held for K = 3 steps, then nothing
    assert np.array_equal(outs[3]["held"][0], outs[0]["img"][0]) and outs[4]["held"][0].max() == 0
    assert outs[1]["img"][0].max() == 0                 # the current image is empty
    o = outs[2]
    assert o["tokens"].shape == (10, TOKEN_DIM) and o["token_valid"].dtype == bool
    assert o["token_valid"][:4].tolist() == [False, True, False, False]   # forward t−3..t: only step 0
    assert o["token_valid"][4:8].tolist() == [False, True, True, True]      # wrist: every step since 0
    sf.reset()
    assert sf(_dummy_obs(0, False, False))["token_valid"].sum() == 0


def test_student_policy_resets_its_memory_between_episodes():
    from learning.policies import StudentPolicy, TeacherPolicy

    torch.manual_seed(0)
    pol = StudentPolicy(StudentNet(StudentConfig(variant="tma")))
    pol.reset(_dummy_obs(0))
    first = [pol.act(_dummy_obs(t)) for t in range(3)]
    pol.reset(_dummy_obs(0))
    again = [pol.act(_dummy_obs(t)) for t in range(3)]
    assert all(np.allclose(a, b) for a, b in zip(first, again)) and first[0].shape == (9,)
    t = TeacherPolicy(TeacherNet())
    P = np.eye(4)
    t.reset(_dummy_obs(0), SimpleNamespace(poses=P[None], widths=np.array([0.04]), scores=np.array([0.7])), (0.1, 0.1, 0.1))
    a = t.act(_dummy_obs(0))
    assert a.shape == (9,) and np.all(np.abs(a) <= 1) and np.isclose(t.last_alpha[0], 1.0)


def test_importing_learning_does_not_import_torch():
    code = "import sys, learning, learning.features; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], check=False, cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


@pytest.mark.parametrize("name,kind", [("teacher", "teacher"), ("student", "student"), ("teacher_pointer", "teacher"),
                                       ("teacher_pointer_lift", "teacher"), ("teacher_pointer_lift_ppo", "teacher"),
                                       ("student_pointer", "student")])
def test_shipped_checkpoints_load_and_act(name, kind):
    """``assets/models/<name>.pt`` loads with ``weights_only=True`` through the bench's loader,
    its JSON names the command that made it, and it returns a bounded 9-D action."""
    from devigrasp.bench.checkpoints import shipped_checkpoint
    from learning.policies import load_policy

    path = shipped_checkpoint(name)
    assert path is not None, f"assets/models/{name}.pt is not shipped"
    pol = load_policy(kind, str(path))
    doc = json.loads(path.with_suffix(".json").read_text())
    assert doc["kind"] == kind and doc["meta"]["command"].startswith(f"devigrasp train {kind} ")
    if name == "teacher_pointer":
        assert doc["config"]["head"] == "pointer" and "teacher_cpu_pointer.json" in doc["meta"]["command"]
    if name == "teacher_pointer_lift":
        assert doc["config"]["lift_head"] and "teacher_cpu_pointer_lift.json" in doc["meta"]["command"]
    if name == "teacher_pointer_lift_ppo":  # PPO on the lift teacher's decisions, from its checkpoint
        assert doc["config"]["lift_head"] and "teacher_cpu_pointer_lift_ppo.json" in doc["meta"]["command"]
        assert doc["meta"]["train_config"]["init_checkpoint"] == "assets/models/teacher_pointer_lift.pt"
        assert doc["meta"]["ppo_updates"] == doc["meta"]["train_config"]["ppo"]["iterations"] == 500
    if name == "student_pointer":  # the pointer student, labelled by the classical thm policy
        assert doc["config"]["pointer"]["lift_head"] and "student_cpu_pointer_thm.json" in doc["meta"]["command"]
        assert doc["meta"]["train_config"]["labeler"] == "thm"
        assert doc["meta"]["train_config"]["pointer_init"] == "assets/models/teacher_pointer_lift_ppo.pt"
    P = np.eye(4)
    grasps = SimpleNamespace(poses=P[None], widths=np.array([0.04]), scores=np.array([0.7]))
    pol.reset(_dummy_obs(0), grasps, (0.1, 0.1, 0.1))
    for t in range(3):
        a = pol.act(_dummy_obs(t))
        assert a.shape == (9,) and np.all(np.isfinite(a)) and np.all(np.abs(a) <= 1)


# --------------------------------------------------------------------------- pointer head

def _top_down_candidate(p=(0.5, 0.0, -0.1)):
    """A G row: pinch at ``p``, approach straight down, closing along y."""
    g = np.zeros(14, np.float32)
    g[0:3] = p
    g[3:6] = [0, 0, -1]
    g[6:9] = [0, 1, 0]
    return g


def test_pointer_offset_and_command_hand_computed():
    from learning.features import candidate_frame, pointer_command, pointer_offset

    g = _top_down_candidate()
    R, p = candidate_frame(g)
    # y = closing × approach = (0, 1, 0) × (0, 0, −1) = (−1, 0, 0)
    assert np.allclose(R, [[0, -1, 0], [0, 0, 1], [-1, 0, 0]]) and np.isclose(np.linalg.det(R), 1)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p + [0, 0, 0.03]                      # 3 cm above the pinch: −3 cm along the approach
    assert np.allclose(pointer_offset(g, T), [-0.03, 0, 0], atol=1e-7)
    T_turned = T.copy()
    T_turned[:3, :3] = R @ np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]])   # 90° about the approach
    assert pointer_offset(g, T_turned) is None
    # goal 10 cm above the pinch, already in the candidate's rotation
    from learning.features import _rpy

    rpy = _rpy(R)
    xi = np.concatenate([p + [0, 0, 0.1], np.sin(rpy), np.cos(rpy), [0.5, -0.1]])
    u = pointer_command(g, [-0.03, 0, 0], xi, slow=False)
    assert np.allclose(u, [0, 0, -1, 0, 0, 0], atol=1e-6)          # −7 cm clipped to −2 cm
    u = pointer_command(g, [-0.03, 0, 0], xi, slow=True, grasp_speed=0.012)
    assert np.allclose(u, [0, 0, -0.6, 0, 0, 0], atol=1e-6)        # capped at 1.2 cm
    xi_near = xi.copy()
    xi_near[2] = p[2] + 0.035
    assert np.allclose(pointer_command(g, [-0.03, 0, 0], xi_near, slow=False), [0, 0, -0.25, 0, 0, 0], atol=1e-5)


def test_pointer_loss_hand_computed():
    from learning.dagger import pointer_loss

    logits = torch.tensor([[0.0, math.log(3.0), float("-inf")], [0.0, 0.0, 0.0]])
    out = {"logits": logits, "gate": torch.tensor([0.0, 0.0]), "stage": torch.tensor([0.0, 9.0]),
           "rest": torch.tensor([[0.5, 0.1, 0.0], [0.9, 0.9, 0.9]]),
           "offset_pre": torch.tensor([[0.5, 0.5, 0.5], [0.5, 0.5, 0.5]]),
           "offset_grasp": torch.tensor([[0.01, 0.0, 0.0], [0.5, 0.5, 0.5]])}
    batch = {"ptr_index": torch.tensor([1.0, -1.0]), "ptr_offset": torch.zeros(2, 3), "ptr_stage": torch.tensor([1.0, 0.0]),
             "label": torch.tensor([[0.0] * 6 + [-0.5, 0.0, 0.0], [0.0] * 9])}
    loss, parts = pointer_loss(out, batch)
    # gate: BCE(0 logit) = ln 2 on both rows; row 0: CE −ln(3/4), the grasp stage's offset 1 cm
    # off → 1 (its pre-grasp offset is not scored), stage BCE(0, 1) = ln 2, (g, v, ω)
    # (0.5 + 0.5)² + 0.1² = 1.01. Row 1 has no candidate: nothing but its gate is scored.
    assert math.isclose(parts["gate"], math.log(2), rel_tol=1e-6)
    assert math.isclose(parts["pointer_ce"], -math.log(0.75), rel_tol=1e-6)
    assert math.isclose(parts["offset"], 1.0, rel_tol=1e-5) and math.isclose(parts["stage"], math.log(2), rel_tol=1e-6)
    assert math.isclose(parts["rest"], 1.01, rel_tol=1e-6)
    assert math.isclose(loss.item(), 2 * math.log(2) - math.log(0.75) + 1.0 + 1.01, rel_tol=1e-5)
    # with both stages' offsets labelled: row 0's pre-grasp offset (0.5, 0.5, 0.5) m against
    # (0.5, 0.5, 0.48) → (2 cm)² = 4, its grasp offset 1 cm off → 1; both valid: (4 + 1) / 2.
    # With the pre-grasp one marked invalid only the grasp one counts: 1.
    batch["ptr_pair"] = torch.tensor([[0.5, 0.5, 0.48, 0.0, 0.0, 0.0], [9.0] * 6])
    batch["ptr_pair_valid"] = torch.tensor([[1.0, 1.0], [1.0, 1.0]])
    assert math.isclose(pointer_loss(out, batch)[1]["offset"], 2.5, rel_tol=1e-4)
    batch["ptr_pair_valid"] = torch.tensor([[0.0, 1.0], [1.0, 1.0]])
    assert math.isclose(pointer_loss(out, batch)[1]["offset"], 1.0, rel_tol=1e-4)


def test_pointer_teacher_drives_the_hand_to_the_attended_candidate():
    from learning.features import pointer_command
    from learning.policies import TeacherPolicy, as_batch

    torch.manual_seed(0)
    net = TeacherNet(TeacherConfig(head="pointer", hidden=(32,), d=16, d_g=16, d_o=8))
    grasps = SimpleNamespace(poses=np.stack([np.eye(4)] * 3), widths=np.full(3, 0.04), scores=np.full(3, 0.5))
    grasps.poses[:, :3, :3] = [[0, -1, 0], [0, 0, 1], [-1, 0, 0]]  # top-down
    grasps.poses[:, 0, 3] = [0.0, 0.05, -0.05]
    pol = TeacherPolicy(net)
    pol.reset(_dummy_obs(0), grasps, (0.12, 0.09, 0.08))
    bias = net.pointer_head[-1].bias
    with torch.no_grad():
        bias[6] = 50.0                                            # gate open
        bias[7] = 50.0                                            # grasp stage: the slow advance
        u = pol.act(_dummy_obs(1))
        f = pol.featurizer(_dummy_obs(1))
        out = net.pointer(as_batch(f))
    k = int(np.argmax(pol.last_alpha))
    assert pol.last_pointer == k and k < 3 and pol.last_alpha[3:].sum() == 0   # padding is never pointed at
    expect = pointer_command(f["G"][k], out["offset_grasp"][0].numpy(), f["xi"], slow=True)
    assert np.allclose(u[:6], expect, atol=1e-6)
    assert np.allclose(u[6:], out["rest"][0].numpy(), atol=1e-6)    # gripper and base: the pointer head's
    with torch.no_grad():
        bias[6] = -50.0                                           # gate shut: the head's command
        u = pol.act(_dummy_obs(2))
        free = net.pointer(as_batch(pol.featurizer(_dummy_obs(2))))["u"][0].numpy()
    assert pol.last_pointer is None and np.allclose(u, free, atol=1e-6)
    assert pol.log[0] == f"1: candidate {k}" and pol.log[-1] == "2: free command"


def test_pointer_head_config_errors():
    with pytest.raises(ValueError, match="valid: direct, pointer"):
        TeacherConfig(head="argmax")
    with pytest.raises(ValueError, match="pooling='attention'"):
        TeacherConfig(head="pointer", pooling="mean")
    with pytest.raises(ValueError, match="no pointer head"):
        TeacherNet(TeacherConfig(hidden=(8,), d=4, d_g=4, d_o=4)).pointer(_teacher_batch())
    from devigrasp.training.config import TrainConfig

    with pytest.raises(ValueError, match="not both"):
        TrainConfig.from_dict({"kind": "teacher", "model": {"head": "pointer"}, "init_checkpoint": "t.pt"})
    with pytest.raises(ValueError, match="temperature"):
        TrainConfig.from_dict({"kind": "teacher", "ppo": {"iterations": 3, "gate_temperature": 0.0}})
    from devigrasp.training.config import resolve_checkpoint

    with pytest.raises(ValueError, match="does not exist"):
        resolve_checkpoint("assets/models/no_such_teacher.pt")


def test_pointer_teacher_checkpoint_round_trip(tmp_path):
    torch.manual_seed(0)
    net = TeacherNet(TeacherConfig(head="pointer", hidden=(16,), d=8, d_g=8, d_o=4)).eval()
    ckpt.save(tmp_path / "p.pt", "teacher", net)
    net2, doc = ckpt.load(tmp_path / "p.pt", "teacher")
    assert doc["config"]["head"] == "pointer" and net2.config.head == "pointer"
    b = _teacher_batch()
    with torch.no_grad():
        a, c = net.pointer(b), net2.pointer(b)
    assert all(torch.equal(a[k], c[k]) for k in ("u", "offset_pre", "offset_grasp", "gate", "stage", "rest", "logits"))


def test_hand_in_candidate_frame_hand_computed():
    from learning.teacher import hand_in_candidate

    g = torch.from_numpy(_top_down_candidate((0.5, 0.0, -0.1)))[None]
    # R columns: x (0, 0, −1), y (−1, 0, 0), z (0, 1, 0); the EE 10 cm above the pinch, 2 cm to +y
    e = torch.tensor([[0.5, 0.02, 0.0, 0.0, 0.0, -1.0, -1.0, 0.0, 0.0]])
    xi = torch.zeros(1, 11)
    xi[0, 0:3] = torch.tensor([0.5, 0.0, -0.07])
    h = hand_in_candidate(g, e, xi)[0]
    assert torch.allclose(h[0:3], torch.tensor([-0.1, 0.0, 0.02]), atol=1e-6)    # 10 cm back along the approach
    assert torch.allclose(h[3:6], torch.tensor([-0.03, 0.0, 0.0]), atol=1e-6)
    assert torch.allclose(h[6:9], torch.tensor([1.0, 0.0, 0.0])) and torch.allclose(h[9:12], torch.tensor([0.0, 1.0, 0.0]))


def test_previous_pointer_shifts_the_labels_by_one_step():
    from learning.dagger import previous_pointer

    ep = {"ptr_index": np.array([-1, 3, 3, 3, -1]), "ptr_stage": np.array([0.0, 0.0, 1.0, 1.0, 1.0])}
    assert previous_pointer(ep).tolist() == [[0, 0], [0, 0], [1, 0], [1, 1], [1, 1]]
    # a DAgger rollout records the learner's own memory, which wins over the labels
    ep["ptr_prev"] = np.zeros((5, 2), np.float32)
    assert previous_pointer(ep).tolist() == [[0, 0]] * 5


def _pointer_policy_at_pregrasp(rule):
    """A pointer policy with one top-down candidate 10 cm under the hand and its goal; the
    head's pre-grasp offset is −10 cm along the approach (so the hand stands on it), its stage
    logit shut."""
    from learning.policies import TeacherPolicy

    torch.manual_seed(0)
    net = TeacherNet(TeacherConfig(head="pointer", hidden=(16,), d=8, d_g=8, d_o=4, stage_rule=rule))
    grasps = SimpleNamespace(poses=np.eye(4)[None].copy(), widths=np.full(1, 0.04), scores=np.full(1, 0.5))
    grasps.poses[0, :3, :3] = [[0, -1, 0], [0, 0, 1], [-1, 0, 0]]  # approach −z (top-down)
    obs = _dummy_obs(0)
    # the candidate at the EE's xy, 10 cm below it (object frame = arm-base frame shifted)
    obs.object_pose_world = obs.arm_base_world @ _translation((0.3, 0.0, 0.1))
    obs.ee_pose_arm_base = np.eye(4)
    obs.ee_pose_arm_base[:3, :3] = grasps.poses[0, :3, :3]
    obs.ee_pose_arm_base[:3, 3] = [0.3, 0.0, 0.2]
    obs.ee_goal = np.array([0.3, 0.0, 0.2, math.pi, 0.0, -math.pi / 2])
    pol = TeacherPolicy(net)
    pol.reset(obs, grasps, (0.05, 0.05, 0.05))
    head = net.pointer_head[-1]
    with torch.no_grad():
        head.weight.zero_()
        head.bias.zero_()
        head.bias[0] = -1.0                                       # o_pre = (−0.1, 0, 0) m: 10 cm back
        head.bias[6] = 50.0                                       # gate open
        head.bias[7] = -50.0                                      # learned stage: pre-grasp
    return pol, obs


def _translation(p):
    T = np.eye(4)
    T[:3, 3] = p
    return T


def test_pointer_stage_rules_switch_to_the_final_advance():
    """``learned`` keeps the head's shut stage; ``arrive`` switches when the goal and the hand
    stand on the pointed pre-grasp (from the second step on the same candidate) and, like
    ``latch``, stays switched when the head's stage logit says otherwise."""
    from learning.policies import TeacherPolicy

    for rule, expect in (("learned", [False, False]), ("latch", [False, False]), ("arrive", [False, True])):
        pol, obs = _pointer_policy_at_pregrasp(rule)
        with torch.no_grad():
            got = []
            for step in (1, 2):
                obs.step = step
                pol.act(obs)
                got.append(pol._last_stage)
        assert pol.last_pointer == 0 and got == expect, rule
    # latched: a stage once on stays on while the gate stays open on the same candidate
    for rule, stays in (("learned", False), ("latch", True)):
        pol, obs = _pointer_policy_at_pregrasp(rule)
        with torch.no_grad():
            pol.net.pointer_head[-1].bias[7] = 50.0
            pol.act(obs)
            pol.net.pointer_head[-1].bias[7] = -50.0
            pol.act(obs)
        assert pol._last_stage is stays, rule
    pol, obs = _pointer_policy_at_pregrasp("arrive")
    obs.ee_pose_arm_base[:3, 3] = [0.3, 0.0, 0.22]                # 2 cm above: beyond 16 mm
    with torch.no_grad():
        pol.act(obs)
        pol.act(obs)
    assert pol._last_stage is False
    pol.stage_rule = "sometimes"
    with pytest.raises(ValueError, match="valid: learned, latch, arrive"):
        pol.act(obs)
    with pytest.raises(ValueError, match="valid: learned, latch, arrive"):
        TeacherConfig(head="pointer", stage_rule="sometimes")
    assert TeacherPolicy.arrive_tolerance == (0.016, 0.24)


def _pointer_policy_at_grasp(close_rule):
    """``_pointer_policy_at_pregrasp``'s policy with the hand and goal on the candidate itself
    (the grasp offset is 0), the head's stage on and its gripper command open (tanh 2)."""
    pol, obs = _pointer_policy_at_pregrasp("arrive")
    pol.close_rule = close_rule
    obs.ee_pose_arm_base[:3, 3] = [0.3, 0.0, 0.1]
    obs.ee_goal = np.array([0.3, 0.0, 0.1, math.pi, 0.0, -math.pi / 2])
    with torch.no_grad():
        pol.net.pointer_head[-1].bias[7] = 50.0                   # learned stage: the grasp
        pol.net.pointer_head[-1].bias[8] = 2.0                    # gripper: open
    return pol, obs


def test_pointer_close_rule_latches_the_jaws_at_the_grasp_then_lifts_with_the_gate_shut():
    """``arrive``: from the second step in the grasp stage on the candidate the jaws close and
    stay closed; the hand holds the grasp (gate open) for ``close_steps`` more steps unless the
    jaws hold something, then the gate shuts (the lift); jaws shut on nothing open again.
    ``learned``: the head's open command at every step."""
    pol, obs = _pointer_policy_at_grasp("learned")
    with torch.no_grad():
        g = [pol.act(obs)[6] for _ in range(6)]
    assert min(g) > 0.9 and pol.last_pointer == 0

    pol, obs = _pointer_policy_at_grasp("arrive")
    assert pol.close_steps == 3 and pol.close_tolerance == (0.008, 0.12)
    with torch.no_grad():
        steps = []
        for step in range(1, 7):
            obs.step = step
            u = pol.act(obs)
            steps.append((round(float(u[6]), 2), pol.last_pointer))
    # 1: first step on the candidate (no latch yet); 2: close; 3-5: hold the grasp; 6: lift
    assert steps[0][0] > 0.9 and steps[0][1] == 0
    assert steps[1:5] == [(-0.5, 0)] * 4, steps                  # 2 N·m, as trained
    assert steps[5] == (-0.5, None), steps
    assert any("close" in line for line in pol.log)
    # holding: the lift starts at once
    pol, obs = _pointer_policy_at_grasp("arrive")
    with torch.no_grad():
        pol.act(obs)
        pol.act(obs)
        obs.gripper_holding = True
        u = pol.act(obs)
    assert u[6] == pol.close_command == -0.5 and pol.last_pointer is None
    # closed on nothing (jaws fully shut, nothing held, after the close steps): open again
    pol, obs = _pointer_policy_at_grasp("arrive")
    with torch.no_grad():
        for _ in range(5):
            pol.act(obs)
        obs.gripper_q = 0.0
        u = pol.act(obs)
    assert u[6] > 0.9 and pol._closed == 0 and "closed on nothing" in pol.log[-1]
    # 2 cm off the grasp and not stalled: no close
    pol, obs = _pointer_policy_at_grasp("arrive")
    with torch.no_grad():
        obs.ee_pose_arm_base[:3, 3] = [0.3, 0.0, 0.12]
        pol.act(obs)
        obs.ee_pose_arm_base[:3, 3] = [0.3, 0.0, 0.115]
        u = pol.act(obs)
    assert u[6] > 0.9
    pol.close_rule = "never"
    with pytest.raises(ValueError, match="valid: learned, arrive"):
        pol.act(obs)
    with pytest.raises(ValueError, match="valid: learned, arrive"):
        TeacherConfig(head="pointer", close_rule="never")


def test_free_target_head_moves_the_goal_toward_its_pose_while_the_gate_is_shut():
    from learning.features import rotation_from_6d, target_command
    from learning.policies import TeacherPolicy, as_batch

    R = rotation_from_6d(np.array([2.0, 0, 0, 1.0, 1.0, 0]))          # Gram–Schmidt: I
    assert np.allclose(R, np.eye(3))
    xi = np.concatenate([[0.3, 0.0, 0.2], np.zeros(3), np.ones(3), [0.0, 0.0]])
    assert np.allclose(target_command([0.31, 0.0, 0.1], np.eye(3), xi), [0.5, 0, -1, 0, 0, 0])
    assert np.allclose(target_command([0.31, 0.0, 0.1], np.eye(3), xi, max_step=0.01)[:3],
                       np.array([0.01, 0, -0.1]) / np.linalg.norm([0.01, 0, -0.1]) * 0.01 / 0.02)
    with pytest.raises(ValueError, match="free_target needs"):
        TeacherConfig(free_target=True)
    torch.manual_seed(0)
    net = TeacherNet(TeacherConfig(head="pointer", free_target=True, hidden=(16,), d=8, d_g=8, d_o=4))
    grasps = SimpleNamespace(poses=np.stack([np.eye(4)] * 2), widths=np.full(2, 0.04), scores=np.full(2, 0.5))
    pol = TeacherPolicy(net)
    pol.reset(_dummy_obs(0), grasps, (0.12, 0.09, 0.08))
    with torch.no_grad():
        net.pointer_head[-1].bias[6] = -50.0                          # gate shut
        u = pol.act(_dummy_obs(1))
        out = net.pointer(as_batch(pol.featurizer(_dummy_obs(1))))
    f = pol.featurizer(_dummy_obs(1))
    expect = target_command(out["free_p"][0].numpy(), rotation_from_6d(out["free_r6"][0].numpy()), f["xi"])
    assert pol.last_pointer is None and np.allclose(u[:6], expect, atol=1e-6)
    assert np.allclose(u[6:], out["u"][0, 6:].numpy(), atol=1e-6)


def test_pointer_policy_keeps_its_candidate_unless_another_is_clearly_preferred():
    from learning.policies import TeacherPolicy

    torch.manual_seed(0)
    net = TeacherNet(TeacherConfig(head="pointer", hidden=(16,), d=8, d_g=8, d_o=4))
    grasps = SimpleNamespace(poses=np.stack([np.eye(4)] * 3), widths=np.full(3, 0.04), scores=np.full(3, 0.5))
    grasps.poses[:, 0, 3] = [0.0, 0.05, -0.05]
    pol = TeacherPolicy(net)
    pol.reset(_dummy_obs(0), grasps, (0.12, 0.09, 0.08))
    with torch.no_grad():
        net.pointer_head[-1].bias[6] = 50.0                        # gate open
        pol.act(_dummy_obs(1))
        k = pol.last_pointer
        other = (k + 1) % 3
        pol.last_pointer = other                                   # as if it had been going there
        alpha = pol.net.pointer(as_batch_(pol.featurizer(_dummy_obs(2))))["alpha"][0]
        pol.act(_dummy_obs(2))
    assert alpha[other] < alpha[k] < pol.switch_ratio * alpha[other]  # untrained: near-uniform
    assert pol.last_pointer == other, "a weight less than twice the current one's does not switch"
    pol.switch_ratio = 1.0                                         # no hysteresis: the argmax
    with torch.no_grad():
        pol.last_pointer = other
        pol.act(_dummy_obs(3))
    assert pol.last_pointer == k


def as_batch_(f):
    from learning.policies import as_batch

    return as_batch(f)


def test_pointer_rpy_delta_is_the_classical_policys():
    """``learning`` may not import the simulator side, so ``learning.features.rpy_delta`` and
    ``COMMAND_SCALE`` are its own copies of the classical policy's ``_rpy_delta`` and the task's
    ``ACTION_SCALE``, and ``rpy_matrix`` of ``controllers.model.rpy_to_matrix``: they must agree
    (the rotations at gimbal lock included)."""
    from controllers.model import rpy_to_matrix
    from devigrasp.policies.classical.geometry import rpy_delta as _rpy_delta
    from devigrasp.task.grasp_task import ACTION_SCALE
    from learning.features import COMMAND_SCALE, rpy_delta, rpy_matrix

    assert np.array_equal(COMMAND_SCALE, ACTION_SCALE)

    rng = np.random.default_rng(0)
    for i in range(300):
        r = rng.uniform(-3.0, 3.0, 3)
        if i % 3 == 0:
            r[1] = math.pi / 2 - rng.uniform(0.0, 1e-3)
        R, goal = rpy_to_matrix(*r), rng.uniform(-3.0, 3.0, 3)
        assert np.allclose(rpy_delta(goal, R), _rpy_delta(goal, R), atol=1e-12)
        assert np.allclose(rpy_matrix(r), R, atol=1e-12)          # the lift's anchor from a goal


def _pose(rpy, p):
    from learning.features import rpy_matrix

    T = np.eye(4)
    T[:3, :3], T[:3, 3] = rpy_matrix(rpy), p
    return T


def test_lift_label_and_command_round_trip_in_the_anchors_frame():
    """A lift waypoint written in the anchor's frame (``lift_label``) and read back by
    ``lift_command`` moves the goal to it; an anchor row rebuilds the anchor's rotation."""
    from learning.features import _rpy, anchor_row, candidate_frame, lift_command, lift_label, target_command

    assert np.allclose(_rpy(_pose((0.3, -1.2, 2.0), (0, 0, 0))[:3, :3]), [0.3, -1.2, 2.0])
    anchor = _pose((0.1, 1.5, 0.2), (0.5, 0.0, 0.02))                 # near top-down, at the grasp
    target = _pose((0.1, 1.0, 0.2), (0.4, 0.01, 0.40))                # up and tilted
    a, label = anchor_row(anchor), lift_label(anchor, target)
    R, p = candidate_frame(a)
    assert np.allclose(R, anchor[:3, :3]) and np.allclose(p, anchor[:3, 3])
    assert np.allclose(p + R @ label[:3], target[:3, 3])
    # the hand's goal at the anchor: the command is the one toward the waypoint itself
    xi = np.concatenate([anchor[:3, 3], np.sin(_rpy(anchor[:3, :3])), np.cos(_rpy(anchor[:3, :3])), [0.5, 0.1]])
    assert np.allclose(lift_command(a, label[:3], label[3:], xi), target_command(target[:3, 3], target[:3, :3], xi),
                       atol=1e-6)
    # the goal on the waypoint: no motion
    xi_t = np.concatenate([target[:3, 3], np.sin(_rpy(target[:3, :3])), np.cos(_rpy(target[:3, :3])), [0.5, 0.1]])
    assert np.allclose(lift_command(a, label[:3], label[3:], xi_t), 0.0, atol=1e-5)  # float32 labels


def test_lift_loss_scores_only_the_experts_lift_steps():
    from learning.dagger import lift_loss, pointer_loss

    out = {"lift_p": torch.tensor([[0.01, 0.0, 0.0], [5.0, 5.0, 5.0]]),
           "lift_r6": torch.tensor([[1.0, 0, 0, 0, 1.0, 0], [9.0] * 6])}
    target = torch.tensor([[0.0, 0, 0, 1.0, 0, 0, 0, 0.9, 0], [0.0] * 9])
    batch = {"lift_target": target, "lift_valid": torch.tensor([1.0, 0.0])}
    loss, parts = lift_loss(out, batch)
    # row 0: 1 cm off → 1; rotation columns 0.1 off in one entry → 10 · 0.01 = 0.1; row 1 unscored
    assert math.isclose(parts["lift_position"], 1.0, rel_tol=1e-5)
    assert math.isclose(parts["lift_rotation"], 0.1, rel_tol=1e-5)
    assert math.isclose(loss.item(), 1.1, rel_tol=1e-5)
    batch["lift_valid"] = torch.zeros(2)
    zero, parts = lift_loss(out, batch)
    assert zero.item() == 0.0 and parts == {}
    # pointer_loss adds it when the head's output holds a lift target
    out.update(logits=torch.zeros(2, 3), gate=torch.zeros(2), stage=torch.zeros(2), rest=torch.zeros(2, 3),
               offset_pre=torch.zeros(2, 3), offset_grasp=torch.zeros(2, 3))
    batch.update(ptr_index=torch.tensor([-1.0, -1.0]), ptr_offset=torch.zeros(2, 3), ptr_stage=torch.zeros(2),
                 label=torch.zeros(2, 9), lift_valid=torch.tensor([1.0, 0.0]))
    total, parts = pointer_loss(out, batch)
    assert math.isclose(total.item(), math.log(2) + 1.1, rel_tol=1e-5) and "lift_position" in parts


def test_lift_head_drives_the_lift_from_the_goal_at_the_close():
    """With ``lift_head`` the lift (the jaws latched shut, the gate shut) moves toward the
    head's target in the frame of the goal's pose at the lift's first step, which stays fixed
    in the world while the lift goes on; an empty close drops the anchor."""
    from learning.features import anchor_row, lift_command
    from learning.policies import as_batch

    with pytest.raises(ValueError, match="lift_head needs"):
        TeacherConfig(lift_head=True)
    pol, obs = _pointer_policy_at_grasp("arrive")
    old = pol.net
    torch.manual_seed(1)
    net = TeacherNet(TeacherConfig(head="pointer", lift_head=True, hidden=(16,), d=8, d_g=8, d_o=4))
    net.load_state_dict({**net.state_dict(), **{k: v for k, v in old.state_dict().items()}})
    pol.net = net.eval()
    with torch.no_grad():
        for _ in range(5):                                        # close, hold the grasp
            u = pol.act(obs)
        assert pol.last_pointer == 0 and pol._anchor is None
        u = pol.act(obs)                                          # the lift
        assert pol.last_pointer is None and u[6] == -0.5 and pol.log[-2:] == ["0: lift", "0: free command"]
        anchor = anchor_row(_pose(obs.ee_goal[3:], obs.ee_goal[:3]))
        out = net.pointer(as_batch(pol.featurizer(obs)), prev=torch.tensor([[0.0, 0.0]]),
                          anchor=torch.from_numpy(anchor)[None])
        f = pol.featurizer(obs)
        expect = lift_command(anchor, out["lift_p"][0].numpy(), out["lift_r6"][0].numpy(), f["xi"])
        assert np.allclose(u[:6], expect, atol=1e-6)
        # the goal moved up 5 cm: the anchor stays where the lift began
        obs.ee_goal = obs.ee_goal + np.array([0, 0, 0.05, 0, 0, 0])
        pol.act(obs)
        T_ab_inv = np.linalg.inv(obs.arm_base_world)
        assert np.allclose((T_ab_inv @ pol._anchor)[:3, 3], anchor[:3], atol=1e-9)
        obs.gripper_q = 0.0                                       # closed on nothing: open again
        pol.act(obs)
    assert pol._closed == 0 and pol._anchor is None


# --------------------------------------------------------------------------- reproducible kernels

def _kernel_hash(env: dict) -> str:
    import os

    ckpt_path = ROOT / "assets" / "models" / "teacher_pointer_lift.pt"
    out = subprocess.run([sys.executable, str(ROOT / "tests" / "_kernel_bits.py"), str(ckpt_path)],
                         env={**os.environ, **env}, capture_output=True, text=True, timeout=120, check=False)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip().splitlines()[-1]


def test_pinned_kernels_give_the_same_bits_on_another_instruction_set():
    """With ``learning.pin_cpu_kernels`` the shipped teacher's outputs on a fixed input are the
    same bits when MKL is held to AVX2 as on this CPU's own choice. (Whether unpinned AVX-512
    and AVX2 kernels differ depends on the CPU, not on the code, so it is not asserted.)"""
    assert _kernel_hash({}) == _kernel_hash({"MKL_ENABLE_INSTRUCTIONS": "AVX2"})


def test_the_bench_pins_the_kernels_before_torch_loads():
    code = ("import os, sys; from devigrasp.bench.episode import make_policy; "
            f"make_policy('teacher', {str(ROOT / 'assets' / 'models' / 'teacher_pointer_lift.pt')!r}); "
            "import torch; print(torch.backends.cpu.get_cpu_capability(), os.environ['MKL_CBWR'])")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120, check=False)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[-2:] == ["DEFAULT", "COMPATIBLE"]
