"""learning.ppo.DecisionPPO: PPO on a pointer-head teacher's gate and candidate, with the rest
of its outputs anchored to the network it started from. Hand-computed values on stand-in
networks, the rollout's draws against the log-probability the update uses, and one update's
direction; the real env's run is in test_learning_smoke."""

import copy
import math
from types import SimpleNamespace

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from learning.ppo import DECISION_KEYS, DecisionPPO, PPOConfig, anchor_loss, decision_log_prob  # noqa: E402
from learning.teacher import TeacherConfig, TeacherNet  # noqa: E402


class _FixedPointer:
    """A stand-in whose pointer head returns fixed gate and attention logits."""

    def __init__(self, gate, logits):
        self.gate, self.logits = torch.as_tensor(gate), torch.as_tensor(logits)
        self.calls = []

    def pointer(self, obs, index=None, prev=None, anchor=None):
        self.calls.append((index.clone(), prev.clone()))
        return {"gate": self.gate.clone(), "logits": self.logits.clone()}


def _decisions(**kw):
    B = len(kw["gate_open"])
    d = {"ptr_prev": torch.zeros(B, 2), "gate_index": torch.zeros(B, dtype=torch.long),
         "gate_free": torch.ones(B), "k_free": torch.zeros(B), "k": torch.full((B,), -1, dtype=torch.long),
         "lift_anchor": torch.zeros(B, 9), "lift_on": torch.zeros(B)}
    d.update({k: (torch.tensor(v) if not torch.is_tensor(v) else v) for k, v in kw.items()})
    return d


def test_decision_log_prob_hand_computed():
    inf = float("inf")
    net = _FixedPointer([1.0, 1.0, 1.0, -3.0], [[1.0, 2.0, -inf]] * 4)
    obs = _decisions(gate_open=[1.0, 0.0, 1.0, 0.0], gate_free=[1.0, 1.0, 1.0, 0.0],
                     k_free=[0.0, 0.0, 1.0, 0.0], k=torch.tensor([-1, -1, 1, -1]),
                     gate_index=torch.tensor([0, 1, 0, 2]), ptr_prev=torch.tensor([[0.0, 0.0], [1.0, 0.0]] * 2))
    logp, ent, _ = decision_log_prob(net, obs, gate_temperature=2.0, pointer_temperature=0.5)

    def logsig(x):
        return -math.log1p(math.exp(-x))

    p = 1 / (1 + math.exp(-0.5))
    h_gate = -(p * math.log(p) + (1 - p) * math.log(1 - p))
    # the candidate: logits / 0.5 = [2, 4, -inf]; k = 1
    lq = 4 - math.log(math.exp(2) + math.exp(4))
    q = [math.exp(2 - math.log(math.exp(2) + math.exp(4))), math.exp(lq)]
    h_k = -sum(x * math.log(x) for x in q)
    assert logp.tolist() == pytest.approx([logsig(0.5), logsig(-0.5), logsig(0.5) + lq, 0.0], abs=1e-6)
    assert ent.tolist() == pytest.approx([h_gate, h_gate, h_gate + h_k, 0.0], abs=1e-6)
    # the gate is read on the candidate and with the memory the rollout read it with
    index, prev = net.calls[0]
    assert index.tolist() == [0, 1, 0, 2] and prev[1].tolist() == [1.0, 0.0]


def test_a_masked_candidate_gets_no_probability_and_is_never_drawn():
    from learning.policies import TeacherPolicy

    inf = float("inf")
    pol = TeacherPolicy.__new__(TeacherPolicy)
    pol.explore, pol.gate_temperature, pol.pointer_temperature = np.random.default_rng(0), 2.0, 0.5
    out = {"gate": torch.tensor([6.0]), "logits": torch.tensor([[0.0, -inf, 0.5, -inf]])}
    draws = [pol._sample_decisions(out, fresh=True)[1] for _ in range(400)]
    assert set(draws) - {None} <= {0, 2}
    assert not pol._sample_decisions(out, fresh=False)[1], "a candidate is drawn only when the gate opens fresh"


def test_the_rollouts_draws_follow_the_log_probability_the_update_uses():
    """The gate's and the candidate's frequencies over 4000 draws of one state match
    exp(decision_log_prob) (fixed seed: the check is deterministic)."""
    from learning.policies import TeacherPolicy

    pol = TeacherPolicy.__new__(TeacherPolicy)
    pol.explore, pol.gate_temperature, pol.pointer_temperature = np.random.default_rng(1), 2.0, 0.5
    logits = torch.tensor([[0.2, -0.1, 0.4, -float("inf")]])
    out = {"gate": torch.tensor([-1.0]), "logits": logits}
    n = 4000
    draws = [pol._sample_decisions(out, fresh=True) for _ in range(n)]
    opened = np.mean([g for g, _ in draws])
    net = _FixedPointer([-1.0], logits)
    p_open = math.exp(float(decision_log_prob(net, _decisions(gate_open=[1.0]))[0][0]))
    assert opened == pytest.approx(p_open, abs=3 * math.sqrt(p_open * (1 - p_open) / n))
    ks = [k for g, k in draws if g]
    for k in range(3):
        obs = _decisions(gate_open=[1.0], k_free=[1.0], k=torch.tensor([k]))
        p_k = math.exp(float(decision_log_prob(net, obs)[0][0])) / p_open
        freq = ks.count(k) / len(ks)
        assert freq == pytest.approx(p_k, abs=3 * math.sqrt(p_k * (1 - p_k) / len(ks)) + 1e-3)


def _pointer_net(seed=0, lift=True):
    torch.manual_seed(seed)
    return TeacherNet(TeacherConfig(head="pointer", lift_head=lift, hidden=(16,), d=8, d_g=8, d_o=4))


def _rollout_batch(net, B=12, N=8, seed=0):
    g = torch.Generator().manual_seed(seed)
    mask = torch.ones(B, N)
    mask[:, N - 2:] = 0
    obs = {"f_o": torch.randn(B, 16, generator=g), "s": torch.randn(B, 7, generator=g),
           "e": torch.randn(B, 9, generator=g), "xi": torch.randn(B, 11, generator=g),
           "G": torch.randn(B, N, 14, generator=g), "G_mask": mask}
    obs.update(_decisions(gate_open=[float(i % 2) for i in range(B)],
                          k_free=[float(i % 4 == 1) for i in range(B)],
                          k=torch.tensor([(i % 3) if i % 4 == 1 else -1 for i in range(B)]),
                          lift_on=[float(i % 3 == 0) for i in range(B)],
                          lift_anchor=torch.randn(B, 9, generator=g)))
    return obs


def _anchor(net, ref, obs):
    return anchor_loss(net, ref, obs).detach()


def test_anchor_loss_is_zero_at_the_start_and_grows_as_the_outputs_move():
    net = _pointer_net()
    ref = copy.deepcopy(net)
    obs = _rollout_batch(net)
    assert float(_anchor(net, ref, obs)) == 0.0
    with torch.no_grad():
        net.lift_head[-1].bias[0] += 0.1                         # the lift target 1 cm off
    lift_only = float(_anchor(net, ref, obs))
    assert lift_only == pytest.approx(1.0, rel=1e-4), "1 cm of lift target = 1, on the lift steps only"
    obs["lift_on"] = torch.zeros_like(obs["lift_on"])
    assert float(_anchor(net, ref, obs)) == 0.0
    with torch.no_grad():
        net.pointer_head[-1].bias[6] += 5.0                      # the gate is PPO's: not anchored
    assert float(_anchor(net, ref, obs)) == 0.0
    with torch.no_grad():
        net.pointer_head[-1].bias[0] += 0.1                      # the pre-grasp offset 1 cm off
    assert float(_anchor(net, ref, obs)) == pytest.approx(1.0, rel=1e-4)


def test_decision_ppo_update_opens_the_gate_where_opening_paid():
    net = _pointer_net(lift=False)
    obs = _rollout_batch(net, B=16)
    obs["gate_open"] = torch.ones(16)
    obs["k_free"] = torch.zeros(16)
    with torch.no_grad():
        logp, _, _ = decision_log_prob(net, obs)
        values = net.value(obs)
    adv = torch.linspace(-1, 1, 16)
    batch = {"obs": obs, "logp": logp, "values": values, "advantages": adv, "returns": values + adv}
    ppo = DecisionPPO(net, copy.deepcopy(net), PPOConfig(learning_rate=3e-3, epochs=4, minibatches=2,
                                                         critic_warmup=0, anchor_coef=1.0),
                      torch.Generator().manual_seed(0))
    stats = ppo.update(batch)
    with torch.no_grad():
        gain = decision_log_prob(net, obs)[0] - logp
    assert gain[adv > 0.5].mean() > 0 > gain[adv < -0.5].mean()
    assert {"surrogate", "value", "approx_kl", "anchor", "std"} <= set(stats) and stats["std"] > 0


def test_decision_ppo_needs_a_pointer_head():
    net = TeacherNet(TeacherConfig(hidden=(8,), d=4, d_g=4, d_o=4))
    with pytest.raises(ValueError, match="pointer-head"):
        DecisionPPO(net, copy.deepcopy(net))


def test_an_exploring_policy_records_its_decisions_and_inference_stays_deterministic():
    from learning.policies import TeacherPolicy
    from tests.test_learning_units import _dummy_obs

    net = _pointer_net(lift=False)
    grasps = SimpleNamespace(poses=np.stack([np.eye(4)] * 3), widths=np.full(3, 0.04), scores=np.full(3, 0.5))
    grasps.poses[:, 0, 3] = [0.0, 0.05, -0.05]
    with torch.no_grad():
        net.pointer_head[-1].bias[6] = 0.0                     # gate near ½: both outcomes drawn
    pol = TeacherPolicy(net)
    pol.reset(_dummy_obs(0), grasps, (0.12, 0.09, 0.08))
    pol.act(_dummy_obs(1))
    d = pol.last_decision
    assert set(DECISION_KEYS) <= set(d) and d["gate_free"] == 0.0 and d["k_free"] == 0.0
    pol.explore = np.random.default_rng(0)
    opened, fresh_draws = [], 0
    for step in range(2, 40):
        was = pol.last_pointer
        pol.act(_dummy_obs(step))
        d = pol.last_decision
        assert d["gate_free"] == 1.0 and d["ptr_prev"][0] == float(was is not None)
        opened.append(bool(d["gate_open"]))
        assert (pol.last_pointer is not None) == bool(d["gate_open"])
        if d["k_free"]:
            fresh_draws += 1
            assert was is None and pol.last_pointer == int(d["k"])
    assert 0 < sum(opened) < len(opened) and fresh_draws > 0
