"""The same PPO loss written with torch autograd and ``torch.distributions.Beta``.

Not used for training. It is (1) the independent reference the tests check the hand-written
numpy gradients against and (2) the eager-torch alternative ``benchmarks/bench_ppo.py`` times
against the numpy update. Imports torch, so nothing in the training or control path imports it.
"""

from __future__ import annotations

import numpy as np
import torch

from wetwell.control.ppo.loss import Minibatch
from wetwell.control.ppo.network import NetLayout


def torch_loss(
    layout: NetLayout, params: torch.Tensor, batch: Minibatch, clip: float, vf_coef: float, ent_coef: float
) -> torch.Tensor:
    """PPO loss of ``batch`` for a flat ``params`` tensor (requires_grad for gradients)."""
    p: dict[str, torch.Tensor] = {}
    i = 0
    for name, shape in layout.shapes.items():
        n = int(np.prod(shape))
        p[name] = params[i : i + n].reshape(shape)
        i += n
    dt = params.dtype
    x = torch.as_tensor(batch.obs, dtype=dt)
    act = torch.tanh if layout.activation == "tanh" else torch.relu
    h = layout.hidden[0]
    h0 = act(x @ p["w0"] + p["b0"])
    hp, hv = h0[:, :h], h0[:, h:]
    for k in range(1, len(layout.hidden)):
        hp = act(hp @ p[f"pi_w{k}"] + p[f"pi_b{k}"])
        hv = act(hv @ p[f"vf_w{k}"] + p[f"vf_b{k}"])
    z = hp @ p["pi_out_w"] + p["pi_out_b"]
    v = (hv @ p["vf_out_w"])[:, 0] + p["vf_out_b"][0]
    ab = 1.0 + torch.nn.functional.softplus(z)
    dist = torch.distributions.Beta(ab[:, : layout.act_dim], ab[:, layout.act_dim :])
    a = torch.as_tensor(batch.actions, dtype=dt).clamp(1e-6, 1 - 1e-6)
    logp = dist.log_prob(a).sum(dim=1)
    ratio = torch.exp(logp - torch.as_tensor(batch.logp_old, dtype=dt))
    adv = torch.as_tensor(batch.advantages, dtype=dt)
    surr = torch.min(ratio * adv, torch.clamp(ratio, 1 - clip, 1 + clip) * adv)
    value_loss = ((v - torch.as_tensor(batch.returns, dtype=dt)) ** 2).mean()
    return -surr.mean() + vf_coef * value_loss - ent_coef * dist.entropy().sum(dim=1).mean()
