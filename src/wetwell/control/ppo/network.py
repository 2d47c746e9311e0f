"""Policy and value networks: two ReLU MLPs with hand-written forward and backward passes.

The paper uses separate policy and value networks, [64, 64] with ReLU (Appendix B). At this
size and a minibatch of 250 the cost of a training step is per-operation overhead, not
arithmetic, so the two networks live in ONE flat parameter vector (one Adam update of ~18k
numbers instead of a dozen tensors) and share one fused first-layer matrix product
(``x @ [W_pi | W_vf]``); deeper layers are separate. ``benchmarks/results/ppo.md`` gives the
numbers behind this choice. Gradients are checked against torch autograd in the tests.

Parameter names (shapes; ``h`` = hidden sizes, ``A`` = act_dim):

============== ========================= ==========================================
``w0``, ``b0``  (obs_dim, 2·h₀), (2·h₀)   first layer, columns [policy | value]
``pi_wK``       (h_{K-1}, h_K)            policy hidden layer K ≥ 1, bias ``pi_bK``
``vf_wK``       (h_{K-1}, h_K)            value hidden layer K ≥ 1, bias ``vf_bK``
``pi_out_w``    (h_last, 2·A)             Beta head: [z_alpha | z_beta], bias ``pi_out_b``
``vf_out_w``    (h_last, 1)               value head, bias ``vf_out_b``
============== ========================= ==========================================
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.floating]

# Orthogonal-initialisation gains (Saxe et al. 2014), the usual PPO choice: hidden layers √2
# for ReLU, a near-zero policy head so every Beta starts at α = β = 1 + ln 2 (mean 0.5).
_GAIN_HIDDEN = float(np.sqrt(2.0))
_GAIN_POLICY_OUT = 0.01
_GAIN_VALUE_OUT = 1.0


@dataclass(frozen=True)
class NetLayout:
    """Where each weight lives in the flat parameter vector."""

    obs_dim: int
    act_dim: int
    hidden: tuple[int, ...] = (64, 64)

    @cached_property
    def shapes(self) -> dict[str, tuple[int, ...]]:
        h = self.hidden
        s: dict[str, tuple[int, ...]] = {"w0": (self.obs_dim, 2 * h[0]), "b0": (2 * h[0],)}
        for k in range(1, len(h)):
            for net in ("pi", "vf"):
                s[f"{net}_w{k}"] = (h[k - 1], h[k])
                s[f"{net}_b{k}"] = (h[k],)
        s["pi_out_w"] = (h[-1], 2 * self.act_dim)
        s["pi_out_b"] = (2 * self.act_dim,)
        s["vf_out_w"] = (h[-1], 1)
        s["vf_out_b"] = (1,)
        return s

    @cached_property
    def size(self) -> int:
        return int(sum(np.prod(shape) for shape in self.shapes.values()))

    def views(self, flat: Array) -> dict[str, Array]:
        """Named, reshaped views into ``flat`` (writes go through to the vector)."""
        out: dict[str, Array] = {}
        i = 0
        for name, shape in self.shapes.items():
            n = int(np.prod(shape))
            out[name] = flat[i : i + n].reshape(shape)
            i += n
        return out

    def init(self, rng: np.random.Generator, dtype: Any = np.float32) -> Array:
        """A fresh flat parameter vector: orthogonal weights, zero biases."""
        flat = np.zeros(self.size, dtype=np.float64)
        p = self.views(flat)
        h0 = self.hidden[0]
        p["w0"][:, :h0] = _orthogonal(rng, (self.obs_dim, h0), _GAIN_HIDDEN)
        p["w0"][:, h0:] = _orthogonal(rng, (self.obs_dim, h0), _GAIN_HIDDEN)
        for k in range(1, len(self.hidden)):
            for net in ("pi", "vf"):
                p[f"{net}_w{k}"][:] = _orthogonal(rng, p[f"{net}_w{k}"].shape, _GAIN_HIDDEN)
        p["pi_out_w"][:] = _orthogonal(rng, p["pi_out_w"].shape, _GAIN_POLICY_OUT)
        p["vf_out_w"][:] = _orthogonal(rng, p["vf_out_w"].shape, _GAIN_VALUE_OUT)
        return flat.astype(dtype)

    def policy_weights(self, flat: Array) -> dict[str, Array]:
        """The policy network alone, as the arrays :func:`policy_forward` takes (views)."""
        p = self.views(flat)
        h0 = self.hidden[0]
        w = {"pi_w0": p["w0"][:, :h0], "pi_b0": p["b0"][:h0]}
        for k in range(1, len(self.hidden)):
            w[f"pi_w{k}"] = p[f"pi_w{k}"]
            w[f"pi_b{k}"] = p[f"pi_b{k}"]
        w["pi_out_w"] = p["pi_out_w"]
        w["pi_out_b"] = p["pi_out_b"]
        return w


def _orthogonal(rng: np.random.Generator, shape: tuple[int, ...], gain: float) -> Array:
    rows, cols = shape
    a = rng.standard_normal((max(rows, cols), min(rows, cols)))
    q, r = np.linalg.qr(a)
    q = q * np.sign(np.diag(r))  # a uniform draw over orthogonal matrices
    return gain * (q if rows >= cols else q.T)


_ONES: dict[tuple[int, Any], Array] = {}


def _colsum(d: Array, out: Array) -> None:
    """out ← Σ_rows d, as a ones-vector product: a quarter of the time of ``np.sum(axis=0)`` here."""
    key = (d.shape[0], d.dtype)
    ones = _ONES.get(key)
    if ones is None:
        ones = _ONES[key] = np.ones(d.shape[0], dtype=d.dtype)
    np.matmul(ones, d, out=out)


def _relu_inplace(a: Array, bias: Array) -> Array:
    """max(a + bias, 0), overwriting ``a`` (fewer temporaries: allocation dominates at this size)."""
    a += bias
    np.maximum(a, 0.0, out=a)
    return a


def _relu_grad_inplace(d: Array, activation: Array) -> None:
    """d ← d · 1[activation > 0], where activation = relu(pre-activation).

    A multiply by the boolean mask: ~15× faster than ``np.copyto(where=)`` / ``np.where`` here,
    whose branchy loops stall on the random sign pattern.
    """
    np.multiply(d, activation > 0.0, out=d)


def policy_forward(weights: Mapping[str, Array], x: Array) -> Array:
    """Beta-head output z (n, 2·act_dim) of the policy network for inputs x (n, obs_dim).

    ``weights`` holds ``pi_w0, pi_b0, …, pi_out_w, pi_out_b`` (see
    :meth:`NetLayout.policy_weights`); numpy only, so a saved policy runs without the trainer.
    """
    h = x
    k = 0
    while f"pi_w{k}" in weights:
        h = np.maximum(h @ weights[f"pi_w{k}"] + weights[f"pi_b{k}"], 0.0)
        k += 1
    return h @ weights["pi_out_w"] + weights["pi_out_b"]


@dataclass
class ForwardCache:
    """Activations kept from :func:`forward` for :func:`backward`."""

    x: Array
    h0: Array
    pi_h: list[Array]
    vf_h: list[Array]


def forward(layout: NetLayout, p: Mapping[str, Array], x: Array) -> tuple[Array, Array, ForwardCache]:
    """Both networks on x (n, obs_dim): Beta head z (n, 2·A), value (n,), and the cache.

    ``p`` is :meth:`NetLayout.views` of the flat parameters, built once by the caller (building
    it costs as much as a layer).
    """
    h = layout.hidden[0]
    h0 = _relu_inplace(x @ p["w0"], p["b0"])
    pi_h, vf_h = [h0[:, :h]], [h0[:, h:]]
    for k in range(1, len(layout.hidden)):
        pi_h.append(_relu_inplace(pi_h[-1] @ p[f"pi_w{k}"], p[f"pi_b{k}"]))
        vf_h.append(_relu_inplace(vf_h[-1] @ p[f"vf_w{k}"], p[f"vf_b{k}"]))
    z = pi_h[-1] @ p["pi_out_w"]
    z += p["pi_out_b"]
    v = (vf_h[-1] @ p["vf_out_w"])[:, 0] + p["vf_out_b"][0]
    return z, v, ForwardCache(x, h0, pi_h, vf_h)


def backward(
    layout: NetLayout,
    p: Mapping[str, Array],
    cache: ForwardCache,
    dz: Array,
    dv: Array,
    g: Mapping[str, Array],
) -> None:
    """Write ∂L/∂params into the views ``g`` of the flat gradient from ∂L/∂z (n, 2·A), ∂L/∂v (n,)."""
    n_hidden = len(layout.hidden)
    np.matmul(cache.pi_h[-1].T, dz, out=g["pi_out_w"])
    _colsum(dz, g["pi_out_b"])
    dv_col = dv[:, None]
    np.matmul(cache.vf_h[-1].T, dv_col, out=g["vf_out_w"])
    g["vf_out_b"][0] = dv.sum()
    h = layout.hidden[0]
    # The first layer's upstream gradient is assembled in place, [policy | value] halves.
    d_h0 = np.empty_like(cache.h0)
    d_pi: Array = d_h0[:, :h] if n_hidden == 1 else dz @ p["pi_out_w"].T
    d_vf: Array = d_h0[:, h:] if n_hidden == 1 else dv_col * p["vf_out_w"][:, 0]
    if n_hidden == 1:
        np.matmul(dz, p["pi_out_w"].T, out=d_pi)
        np.multiply(dv_col, p["vf_out_w"][:, 0], out=d_vf)  # an outer product: cheaper than a k=1 GEMM
    for k in range(n_hidden - 1, 0, -1):
        _relu_grad_inplace(d_pi, cache.pi_h[k])
        _relu_grad_inplace(d_vf, cache.vf_h[k])
        np.matmul(cache.pi_h[k - 1].T, d_pi, out=g[f"pi_w{k}"])
        _colsum(d_pi, g[f"pi_b{k}"])
        np.matmul(cache.vf_h[k - 1].T, d_vf, out=g[f"vf_w{k}"])
        _colsum(d_vf, g[f"vf_b{k}"])
        if k == 1:
            np.matmul(d_pi, p["pi_w1"].T, out=d_h0[:, :h])
            np.matmul(d_vf, p["vf_w1"].T, out=d_h0[:, h:])
        else:
            d_pi = d_pi @ p[f"pi_w{k}"].T
            d_vf = d_vf @ p[f"vf_w{k}"].T
    _relu_grad_inplace(d_h0, cache.h0)
    np.matmul(cache.x.T, d_h0, out=g["w0"])
    _colsum(d_h0, g["b0"])


def normalize_obs(x: Array, mean: Array, std: Array, clip: float) -> Array:
    """(x − mean) / std, clipped to ±clip: the network's input scale (same dtype as ``mean``)."""
    return np.clip((x - mean) / std, -clip, clip).astype(mean.dtype, copy=False)
