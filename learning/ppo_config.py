"""PPO hyper-parameters, importable without torch (``devigrasp train`` reads them from
its JSON configs before deciding whether torch is needed)."""

from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class PPOConfig:
    learning_rate: float = 1e-4
    epochs: int = 4
    minibatches: int = 4
    clip: float = 0.2
    value_clip: float = 0.2
    value_coef: float = 1.0
    entropy_coef: float = 0.0
    gamma: float = 0.99
    lam: float = 0.95
    max_grad_norm: float = 1.0
    bc_coef: float = 0.5
    """Weight of the MSE toward the expert's label on the rollout states (0: pure PPO)."""
    bc_decay: float = 0.97
    """``bc_coef`` is multiplied by this after every update."""
    critic_warmup: int = 2
    """Updates at the start that train the critic only (the BC actor has no critic yet)."""
    gate_temperature: float = 2.0
    pointer_temperature: float = 0.5
    """Pointer head (``learning.ppo.DecisionPPO``): the temperatures of the gate's Bernoulli
    and the candidate's softmax that its rollouts draw from."""
    anchor_coef: float = 1.0
    """Pointer head: weight of ``learning.ppo.anchor_loss`` (the deterministic outputs kept
    near the fine-tuning's start)."""

    def to_dict(self) -> dict:
        return asdict(self)
