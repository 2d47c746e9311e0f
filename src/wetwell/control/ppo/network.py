"""Policy and value networks: two MLPs with hand-written forward and backward passes.

The paper uses separate policy and value networks, [64, 64] with ReLU (Appendix B); ReLU or
tanh may be chosen here (``activation``), and the value network may have its own widths
(``hidden_vf``, the same depth). At this
size and a minibatch of 250 the cost of a training step is per-operation overhead, not
arithmetic, so the two networks live in ONE flat parameter vector (one Adam update of ~18k
numbers instead of a dozen tensors), with the first layers side by side in one matrix
``[W_pi | W_vf]``, and every weight stored directly before its bias so that ``[w; b]`` is one
view: with a ones column on each layer's input (:class:`ForwardCache`), one product applies
weights and bias and yields both gradients. ``benchmarks/results/ppo.md`` gives the numbers
behind these choices. Gradients are checked against torch autograd in the tests.

Parameter names (shapes; ``h`` / ``g`` = policy / value hidden sizes, ``A`` = act_dim):

============== ============================= ==========================================
``w0``, ``b0``  (obs_dim, h₀ + g₀), (h₀ + g₀)  first layer, columns [policy | value]
``pi_wK``       (h_{K-1}, h_K)                policy hidden layer K ≥ 1, bias ``pi_bK``
``vf_wK``       (g_{K-1}, g_K)                value hidden layer K ≥ 1, bias ``vf_bK``
``pi_out_w``    (h_last, 2·A)                 Beta head: [z_alpha | z_beta], bias ``pi_out_b``
``vf_out_w``    (g_last, 1)                   value head, bias ``vf_out_b``
``l0``, ``pi_lK``, ``vf_lK``, ``pi_out``, ``vf_out``   the same weights with their bias as
                a last row, (rows + 1, cols): views, not extra parameters
============== ========================= ==========================================
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.floating]

# Orthogonal-initialisation gains (Saxe et al. 2014), the usual PPO choice: hidden layers √2
# for ReLU, a near-zero policy head so every Beta starts at α = β = 1 + ln 2 (mean 0.5).
_GAIN_HIDDEN = {"relu": float(np.sqrt(2.0)), "tanh": 5.0 / 3.0}
Activation = Literal["relu", "tanh"]
ACTIVATIONS: tuple[Activation, ...] = ("relu", "tanh")
_GAIN_POLICY_OUT = 0.01
_GAIN_VALUE_OUT = 1.0


@dataclass(frozen=True)
class NetLayout:
    """Where each weight lives in the flat parameter vector."""

    obs_dim: int
    act_dim: int
    hidden: tuple[int, ...] = (64, 64)  # the policy network's (and the value network's by default)
    hidden_vf: tuple[int, ...] | None = None  # the value network's widths, same depth
    activation: Activation = "relu"

    def __post_init__(self) -> None:
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {ACTIVATIONS}, got {self.activation!r}")
        if not self.hidden or len(self.vf_hidden) != len(self.hidden):
            raise ValueError(
                f"hidden {list(self.hidden)} and hidden_vf {list(self.vf_hidden)} must be non-empty and of the same depth"
            )

    @property
    def vf_hidden(self) -> tuple[int, ...]:
        """The value network's hidden widths."""
        return self.hidden if self.hidden_vf is None else tuple(self.hidden_vf)

    @cached_property
    def shapes(self) -> dict[str, tuple[int, ...]]:
        widths = {"pi": self.hidden, "vf": self.vf_hidden}
        h, g = widths["pi"], widths["vf"]
        s: dict[str, tuple[int, ...]] = {"w0": (self.obs_dim, h[0] + g[0]), "b0": (h[0] + g[0],)}
        for k in range(1, len(h)):
            for net in ("pi", "vf"):
                s[f"{net}_w{k}"] = (widths[net][k - 1], widths[net][k])
                s[f"{net}_b{k}"] = (widths[net][k],)
        s["pi_out_w"] = (h[-1], 2 * self.act_dim)
        s["pi_out_b"] = (2 * self.act_dim,)
        s["vf_out_w"] = (g[-1], 1)
        s["vf_out_b"] = (1,)
        return s

    @cached_property
    def size(self) -> int:
        return int(sum(np.prod(shape) for shape in self.shapes.values()))

    def views(self, flat: Array) -> dict[str, Array]:
        """Named, reshaped views into ``flat`` (writes go through to the vector).

        Besides the names of :attr:`shapes`, each layer after the first has a bias-augmented
        view: ``pi_l{k}`` / ``vf_l{k}`` is ``[w; b]`` of shape (h_{K-1} + 1, h_K) and
        ``pi_out`` / ``vf_out`` the same for the heads. They exist because every weight is
        stored directly before its bias, so the pair is one contiguous block.
        """
        out: dict[str, Array] = {}
        offset: dict[str, int] = {}
        i = 0
        for name, shape in self.shapes.items():
            n = int(np.prod(shape))
            out[name] = flat[i : i + n].reshape(shape)
            offset[name] = i
            i += n
        aug = {"l0": "w0"} | {
            f"{net}_l{k}": f"{net}_w{k}" for k in range(1, len(self.hidden)) for net in ("pi", "vf")
        }
        aug |= {"pi_out": "pi_out_w", "vf_out": "vf_out_w"}
        for name, w in aug.items():
            rows, cols = self.shapes[w]
            out[name] = flat[offset[w] : offset[w] + (rows + 1) * cols].reshape(rows + 1, cols)
        return out

    def init(self, rng: np.random.Generator, dtype: Any = np.float32) -> Array:
        """A fresh flat parameter vector: orthogonal weights, zero biases."""
        flat = np.zeros(self.size, dtype=np.float64)
        p = self.views(flat)
        h0, gain = self.hidden[0], _GAIN_HIDDEN[self.activation]
        p["w0"][:, :h0] = _orthogonal(rng, (self.obs_dim, h0), gain)
        p["w0"][:, h0:] = _orthogonal(rng, (self.obs_dim, self.vf_hidden[0]), gain)
        for k in range(1, len(self.hidden)):
            for net in ("pi", "vf"):
                p[f"{net}_w{k}"][:] = _orthogonal(rng, p[f"{net}_w{k}"].shape, gain)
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


def policy_forward(weights: Mapping[str, Array], x: Array, activation: Activation = "relu") -> Array:
    """Beta-head output z (n, 2·act_dim) of the policy network for inputs x (n, obs_dim).

    ``weights`` holds ``pi_w0, pi_b0, …, pi_out_w, pi_out_b`` (see
    :meth:`NetLayout.policy_weights`); numpy only, so a saved policy runs without the trainer.
    """
    act = np.tanh if activation == "tanh" else _relu
    h = x
    k = 0
    while f"pi_w{k}" in weights:
        h = act(h @ weights[f"pi_w{k}"] + weights[f"pi_b{k}"])
        k += 1
    return h @ weights["pi_out_w"] + weights["pi_out_b"]


def _relu(x: Array) -> Array:
    return np.maximum(x, 0.0)


class ForwardCache:
    """Activations of :func:`forward` kept for :func:`backward`, and the backward pass's buffers.

    Preallocated for ``n`` rows and reused call after call (at [64, 64] allocating and adding
    biases cost as much as the arithmetic), so a cache passed back to :func:`forward` is
    overwritten. Every layer's input carries a ones column, so one product applies a layer's
    weights *and* bias (the ``l0``, ``*_l{k}``, ``*_out`` views of :meth:`NetLayout.views`):
    ``x1`` is [x | 1] (n, obs_dim + 1) and hidden layer k is stored as
    [policy | 1 | value | 1] (n, h_k + g_k + 2). ReLU runs over the whole layer (it leaves the
    ones at 1); tanh, which would not, runs over the units alone.
    """

    def __init__(self, layout: NetLayout, n: int, dtype: Any):
        self.n, self.dtype = n, np.dtype(dtype)
        self.x1: Array = np.ones((n, layout.obs_dim + 1), dtype=dtype)
        self.h: list[Array] = []
        self.d: list[Array] = []  # ∂L/∂(pre-activation) per layer, in h's columns (ones columns 0)
        self.tanh = layout.activation == "tanh"
        for width, width_vf in zip(layout.hidden, layout.vf_hidden, strict=True):
            h = np.empty((n, width + width_vf + 2), dtype=dtype)
            h[:, width] = h[:, -1] = 1.0
            self.h.append(h)
            self.d.append(np.zeros((n, width + width_vf + 2), dtype=dtype))
        # Views made once (slicing costs as much as a small op): per layer, the policy and value
        # blocks with their ones column (inputs of the next layer) and the units alone.
        w = layout.hidden
        self.blocks = [(h[:, : w[k] + 1], h[:, w[k] + 1 :]) for k, h in enumerate(self.h)]
        self.units = [(h[:, : w[k]], h[:, w[k] + 1 : -1]) for k, h in enumerate(self.h)]
        self.d_units = [(d[:, : w[k]], d[:, w[k] + 1 : -1]) for k, d in enumerate(self.d)]
        # The heads are stored transposed, (2·A, n) and (1, n): the Beta head's consumers
        # (distribution.head_log_prob) work along rows of n; forward returns z as zt.T.
        self.zt: Array = np.empty((2 * layout.act_dim, n), dtype=dtype)
        self.vt: Array = np.empty((1, n), dtype=dtype)


def forward(
    layout: NetLayout, p: Mapping[str, Array], x: Array, cache: ForwardCache | None = None
) -> tuple[Array, Array, ForwardCache]:
    """Both networks on x (n, obs_dim): Beta head z (n, 2·A), value (n,), and the cache.

    ``p`` is :meth:`NetLayout.views` of the flat parameters, built once by the caller (building
    it costs as much as a layer). ``cache`` (a :class:`ForwardCache` of n rows) is reused when
    given; z (the transpose of a C-ordered (2·A, n) array) and v are views into it.
    """
    n = x.shape[0]
    if cache is None or cache.n != n or cache.dtype != x.dtype:
        cache = ForwardCache(layout, n, x.dtype)
    h0 = layout.hidden[0]
    np.copyto(cache.x1[:, :-1], x)
    h0_pi, h0_vf = cache.units[0]
    np.matmul(cache.x1, p["l0"][:, :h0], out=h0_pi)
    np.matmul(cache.x1, p["l0"][:, h0:], out=h0_vf)
    _activate(cache, 0)
    for k in range(1, len(layout.hidden)):
        prev_pi, prev_vf = cache.blocks[k - 1]
        h_pi, h_vf = cache.units[k]
        np.matmul(prev_pi, p[f"pi_l{k}"], out=h_pi)
        np.matmul(prev_vf, p[f"vf_l{k}"], out=h_vf)
        _activate(cache, k)
    last_pi, last_vf = cache.blocks[-1]
    np.matmul(p["pi_out"].T, last_pi.T, out=cache.zt)
    np.matmul(p["vf_out"].T, last_vf.T, out=cache.vt)
    return cache.zt.T, cache.vt[0], cache


def _activate(cache: ForwardCache, k: int) -> None:
    """Layer k's activation in place: ReLU over the whole layer (the ones columns stay 1), tanh
    over the units alone (tanh(1) is not 1: applied to a ones column it would scale every bias)."""
    if cache.tanh:
        for units in cache.units[k]:
            np.tanh(units, out=units)
    else:
        np.maximum(cache.h[k], 0.0, out=cache.h[k])


def _activation_grad(cache: ForwardCache, k: int) -> None:
    """∂L/∂(pre-activation) of layer k from ∂L/∂(activation), in place in ``cache.d[k]``.

    The ones columns of ``d`` are 0 and stay 0 (their h is 1: ReLU's mask keeps 0 · 1, tanh's
    1 − h² is 0).
    """
    d, h = cache.d[k], cache.h[k]
    if cache.tanh:
        d *= 1.0 - h * h
    else:
        np.multiply(d, h > 0.0, out=d)  # ReLU: a multiply by the mask beats np.where


def backward(
    layout: NetLayout,
    p: Mapping[str, Array],
    cache: ForwardCache,
    dz: Array,
    dv: Array,
    g: Mapping[str, Array],
) -> None:
    """Write ∂L/∂params into the views ``g`` of the flat gradient from ∂L/∂z (n, 2·A), ∂L/∂v (n,).

    Every product below yields a weight's and its bias's gradient together (ones columns).
    """
    last_pi, last_vf = cache.blocks[-1]
    dv_col = dv[:, None]
    np.matmul(last_pi.T, dz, out=g["pi_out"])
    np.matmul(last_vf.T, dv_col, out=g["vf_out"])
    d_pi, d_vf = cache.d_units[-1]
    np.matmul(dz, p["pi_out_w"].T, out=d_pi)
    np.multiply(dv_col, p["vf_out_w"][:, 0], out=d_vf)  # an outer product: cheaper than a k=1 GEMM
    for k in range(len(layout.hidden) - 1, 0, -1):
        _activation_grad(cache, k)
        prev_pi, prev_vf = cache.blocks[k - 1]
        np.matmul(prev_pi.T, d_pi, out=g[f"pi_l{k}"])
        np.matmul(prev_vf.T, d_vf, out=g[f"vf_l{k}"])
        up_pi, up_vf = cache.d_units[k - 1]
        np.matmul(d_pi, p[f"pi_w{k}"].T, out=up_pi)
        np.matmul(d_vf, p[f"vf_w{k}"].T, out=up_vf)
        d_pi, d_vf = up_pi, up_vf
    h0 = layout.hidden[0]
    _activation_grad(cache, 0)
    np.matmul(cache.x1.T, d_pi, out=g["l0"][:, :h0])
    np.matmul(cache.x1.T, d_vf, out=g["l0"][:, h0:])


def normalize_obs(x: Array, mean: Array, std: Array, clip: float) -> Array:
    """(x − mean) / std, clipped to ±clip: the network's input scale (same dtype as ``mean``)."""
    y = (x - mean) / std
    # minimum/maximum in place: np.clip's Python wrapper costs more than the arithmetic here
    np.minimum(y, clip, out=y)
    np.maximum(y, -clip, out=y)
    return y.astype(mean.dtype, copy=False)
