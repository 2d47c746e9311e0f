"""A task a correct PPO must learn: track a target with a [0, 1] Beta action."""

from __future__ import annotations

import numpy as np

from wetwell.control.ppo.policy import load_policy
from wetwell.control.ppo.train import PPOConfig, train


def test_learns_the_optimal_mean_action(one_pump_station, tracking_env_cls, tmp_path):
    cfg = PPOConfig(
        iterations=120, learning_rate=2e-3, lr_final_frac=0.3, epochs=10, checkpoint_every=1000, seed=1
    )
    env = tracking_env_cls(one_pump_station, cfg.n_envs)
    train(env, None, cfg, tmp_path, progress=False)
    policy = load_policy(tmp_path / "policy", station=one_pump_station, obs_names=("target",))
    targets = np.linspace(0.2, 0.8, 13)
    before = 0.5  # an untrained policy's mean action (α = β), error up to 0.3
    learned = policy.act(targets[:, None])[:, 0]
    assert np.max(np.abs(learned - targets)) < 0.02, learned - targets
    assert np.max(np.abs(before - targets)) > 0.25
    a, b = policy.beta_params(targets[:, None])
    assert np.all(a + b > 12.0)  # the policy also became confident (std < 0.14)
