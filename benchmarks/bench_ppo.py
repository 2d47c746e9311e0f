"""Benchmark: PPO training throughput, ours against Stable-Baselines3, on the toy tank.

Both trainers run the paper's configuration (Appendix B): 750 transitions per update,
minibatch 250, [64, 64] ReLU policy and value networks, the same number of epochs, on the
same environment (``wetwell.control.ppo.toy.ToyTankEnv``: 72 observations, 5 pumps).
Measured:

* our trainer, full loop (rollout + GAE + update; evaluation off): environment steps per
  second, median of ``--repeats`` runs, with the rollout/update split;
* one gradient step (minibatch 250) of our numpy update against the same loss written with
  torch autograd + ``torch.optim.Adam`` (``torch_ref.py``), at 1 and 2 threads — the choice of
  engine;
* SB3 ``PPO`` when ``stable_baselines3`` is importable (otherwise "peer not installed"): its
  default diagonal-Gaussian ``MlpPolicy`` (SB3 has no Beta policy; actions clipped to [0, 1]),
  25 envs × 30 steps = 750 per update through an SB3 ``VecEnv`` adapter.

The full paper run (15k × 750 = 11.25 M steps) is estimated from the measured rate.
Writes ``benchmarks/results/ppo.md``.

    .venv/bin/python benchmarks/bench_ppo.py [--iterations 300] [--repeats 3] [--epochs 10]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from datetime import UTC, datetime
from pathlib import Path
from tempfile import TemporaryDirectory
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from wetwell.config import default_station_path, load_station
from wetwell.control.ppo.distribution import beta_log_prob, beta_params, beta_sample
from wetwell.control.ppo.loss import Adam, Minibatch, ppo_loss_and_grad
from wetwell.control.ppo.network import NetLayout, forward
from wetwell.control.ppo.toy import ToyTankEnv
from wetwell.control.ppo.train import PPOConfig, train

RESULTS = Path(__file__).parent / "results" / "ppo.md"
PAPER_STEPS = 15_000 * 750  # Appendix B
TARGET_S = 600.0
SB3_REFERENCE_BETA = 6300  # steps/s, SB3 PPO with a Beta policy on a trivial env of this shape (issue 6)


def cpu_model() -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or "unknown"


def load_average() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "n/a"


def measure_ours(iterations: int, repeats: int, epochs: int) -> dict[str, Any]:
    station = load_station(default_station_path())
    cfg = PPOConfig(iterations=iterations, epochs=epochs, eval_every=10**9, checkpoint_every=10**9)
    runs = []
    for r in range(repeats):
        env = ToyTankEnv(station, cfg.n_envs)
        with TemporaryDirectory() as tmp:
            res = train(env, None, cfg.model_copy(update={"seed": r}), tmp, progress=False)
        runs.append(res)
    rates = [r.steps_per_s for r in runs]
    cpu_rates = [r.steps_per_cpu_s for r in runs]
    best = runs[int(np.argsort(rates)[len(rates) // 2])]
    per_iter = lambda s: 1000 * s / iterations  # noqa: E731
    return {
        "rates": rates,
        "median": statistics.median(rates),
        "cpu_rates": cpu_rates,
        "cpu_median": statistics.median(cpu_rates),
        "rollout_ms": per_iter(best.rollout_s),
        "update_ms": per_iter(best.update_s),
        "grad_steps": epochs * -(-750 // 250),
    }


def _minibatch(layout: NetLayout, rng: np.random.Generator, dtype: Any) -> tuple[np.ndarray, Minibatch]:
    flat = layout.init(rng, dtype)
    obs = rng.normal(size=(250, layout.obs_dim)).astype(dtype)
    z, _, _ = forward(layout, layout.views(flat), obs)
    a, b = beta_params(z)
    act = beta_sample(rng, a, b)
    logp = beta_log_prob(act, a, b).sum(axis=1)
    adv, ret = rng.normal(size=250).astype(dtype), rng.normal(size=250).astype(dtype)
    return flat, Minibatch(obs, act, logp, adv, ret)


def measure_update_step(n: int = 2000, budget_s: float = 3.0) -> dict[str, tuple[float, float]]:
    """(wall, CPU) microseconds per gradient step (loss, gradient, Adam) of minibatch 250.

    Each variant runs ``n`` steps or ``budget_s`` seconds, whichever ends first.
    """
    layout = NetLayout(72, 5)
    out: dict[str, tuple[float, float]] = {}
    for dtype in (np.float32, np.float64):
        flat, mb = _minibatch(layout, np.random.default_rng(0), dtype)
        grad = np.zeros_like(flat)
        pv, gv = layout.views(flat), layout.views(grad)
        adam = Adam(layout.size, dtype)
        for threads in (1, 2):
            with threadpool_limits(limits=threads, user_api="blas"):
                for _ in range(20):
                    ppo_loss_and_grad(layout, pv, mb, 0.2, 1.0, 0.0, gv)
                t, c = time.perf_counter(), time.process_time()
                k = 0
                while k < n and time.perf_counter() - t < budget_s:
                    ppo_loss_and_grad(layout, pv, mb, 0.2, 1.0, 0.0, gv)
                    adam.step(flat, grad, 1e-6)
                    k += 1
                out[f"numpy {np.dtype(dtype).name}, {threads} BLAS thread(s)"] = (
                    (time.perf_counter() - t) / k * 1e6,
                    (time.process_time() - c) / k * 1e6,
                )
    try:
        import torch

        from wetwell.control.ppo.torch_ref import torch_loss
    except ImportError:
        return out
    flat, mb = _minibatch(layout, np.random.default_rng(0), np.float32)
    for threads in (1, 2):
        torch.set_num_threads(threads)
        p = torch.tensor(flat, requires_grad=True)
        opt = torch.optim.Adam([p], lr=1e-6)
        tmb = Minibatch(
            *(torch.as_tensor(x) for x in (mb.obs, mb.actions, mb.logp_old, mb.advantages, mb.returns))
        )

        def step(opt: Any = opt, p: Any = p, tmb: Any = tmb) -> None:
            opt.zero_grad(set_to_none=True)
            torch_loss(layout, p, tmb, 0.2, 1.0, 0.0).backward()
            opt.step()

        for _ in range(20):
            step()
        t, c = time.perf_counter(), time.process_time()
        k = 0
        while k < n and time.perf_counter() - t < budget_s:
            step()
            k += 1
        out[f"torch eager float32, {threads} thread(s)"] = (
            (time.perf_counter() - t) / k * 1e6,
            (time.process_time() - c) / k * 1e6,
        )
    return out


def measure_sb3(total_steps: int, epochs: int) -> dict[str, Any] | None:
    """SB3 PPO steps/s on the toy tank, or None when SB3 is not installed."""
    try:
        import gymnasium as gym
        import torch
        from stable_baselines3 import PPO
        from stable_baselines3.common.vec_env import VecEnv
    except ImportError:
        return None

    station = load_station(default_station_path())
    n_envs, n_steps = 25, 30  # 750 per update and 3 full minibatches of 250

    class ToyVecEnv(VecEnv):  # type: ignore[misc]
        """The batched toy tank behind SB3's VecEnv interface; reward divided by 600 as ours."""

        def __init__(self) -> None:
            self.env = ToyTankEnv(station, n_envs)
            obs_space = gym.spaces.Box(-np.inf, np.inf, (self.env.obs_dim,), np.float32)
            act_space = gym.spaces.Box(0.0, 1.0, (self.env.act_dim,), np.float32)
            super().__init__(n_envs, obs_space, act_space)
            self._rng = np.random.default_rng(0)
            self._actions: np.ndarray | None = None

        def reset(self) -> np.ndarray:
            return self.env.reset(self._rng)

        def step_async(self, actions: np.ndarray) -> None:
            self._actions = actions

        def step_wait(self) -> Any:
            obs, r, term, trunc, info = self.env.step(self._actions)
            infos: list[dict[str, Any]] = [{} for _ in range(n_envs)]
            for i in np.flatnonzero(term | trunc):
                infos[i] = {
                    "terminal_observation": info["final_obs"][i],
                    "TimeLimit.truncated": bool(trunc[i]),
                }
            return obs, (r / 600.0).astype(np.float32), term | trunc, infos

        def close(self) -> None: ...

        def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
            return [getattr(self.env, attr_name, None)] * n_envs

        def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None: ...

        def env_method(self, method_name: str, *args: Any, indices: Any = None, **kwargs: Any) -> list[Any]:
            return [None] * n_envs

        def env_is_wrapped(self, wrapper_class: Any, indices: Any = None) -> list[bool]:
            return [False] * n_envs

    torch.set_num_threads(1)
    model = PPO(
        "MlpPolicy",
        ToyVecEnv(),
        n_steps=n_steps,
        batch_size=250,
        n_epochs=epochs,
        learning_rate=1.5e-4,
        gamma=0.99,
        gae_lambda=0.95,
        clip_range=0.2,
        ent_coef=0.0,
        vf_coef=1.0,
        max_grad_norm=1e9,
        policy_kwargs={"net_arch": {"pi": [64, 64], "vf": [64, 64]}, "activation_fn": torch.nn.ReLU},
        device="cpu",
        seed=0,
        verbose=0,
    )
    model.learn(total_timesteps=750 * 5)  # warm-up
    t, c = time.perf_counter(), time.process_time()
    model.learn(total_timesteps=total_steps, reset_num_timesteps=False)
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    import stable_baselines3

    return {
        "rate": total_steps / wall,
        "cpu_rate": total_steps / cpu,
        "version": stable_baselines3.__version__,
        "steps": total_steps,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--iterations", type=int, default=300, help="PPO iterations per run of ours")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--epochs", type=int, default=PPOConfig().epochs)
    ap.add_argument("--sb3-steps", type=int, default=750 * 60)
    args = ap.parse_args()

    load_before = load_average()
    ours = measure_ours(args.iterations, args.repeats, args.epochs)
    steps = measure_update_step()
    sb3 = measure_sb3(args.sb3_steps, args.epochs)
    load_after = load_average()

    import torch

    est_s = PAPER_STEPS / ours["median"]
    est_cpu_s = PAPER_STEPS / ours["cpu_median"]
    lines = [
        "# PPO training throughput",
        "",
        f"Date: {datetime.now(UTC):%Y-%m-%d %H:%M} UTC  ",
        f"Machine: {cpu_model()}, {os.cpu_count()} cores, {platform.system()} {platform.release()}; "
        f"load average {load_before} before, {load_after} after (the machine is shared)  ",
        f"Versions: python {platform.python_version()}, numpy {np.__version__}, torch {torch.__version__}  ",
        f"Command: `.venv/bin/python benchmarks/bench_ppo.py --iterations {args.iterations} "
        f"--repeats {args.repeats} --epochs {args.epochs}`",
        "",
        "Environment: toy tank (`wetwell.control.ppo.toy`), 72 observations, 5 pumps, 38 slots × 20 steps "
        "(750 trained transitions per update). Configuration: Appendix B — minibatch 250, "
        f"{args.epochs} epochs ({ours['grad_steps']} gradient steps per update), [64, 64] ReLU, float32.",
        "",
        f"## Result: wall {'PASS' if est_s < TARGET_S else 'FAIL'}, per CPU-second "
        f"{'PASS' if est_cpu_s < TARGET_S else 'FAIL'} (target: 11.25 M steps in < 10 min, ≈ 18,750 steps/s)",
        "",
        "Wall-clock rates depend on what else runs on the machine; steps per CPU-second is what the",
        "single-threaded loop reaches on an idle core (it measures process CPU time).",
        "",
        "| trainer | env steps/s wall (median) | runs | steps per CPU-s (median) | full paper run, wall / CPU |",
        "|---|---|---|---|---|",
        f"| ours (numpy, rollout + update) | **{ours['median']:,.0f}** | "
        f"{', '.join(f'{r:,.0f}' for r in ours['rates'])} | **{ours['cpu_median']:,.0f}** | "
        f"**{est_s / 60:.1f} min / {est_cpu_s / 60:.1f} min** |",
    ]
    if sb3 is None:
        lines.append("| Stable-Baselines3 PPO | peer not installed (`pip install -e .[bench]`) | – | – | – |")
    else:
        lines.append(
            f"| SB3 {sb3['version']} PPO, Gaussian MlpPolicy | {sb3['rate']:,.0f} | 1 × {sb3['steps']:,} steps | "
            f"{sb3['cpu_rate']:,.0f} | {PAPER_STEPS / sb3['rate'] / 60:.1f} min / "
            f"{PAPER_STEPS / sb3['cpu_rate'] / 60:.1f} min |"
        )
    lines += [
        f"| SB3 PPO, Beta policy (reference figure given in issue 6, not measured here) | ~{SB3_REFERENCE_BETA:,} | – "
        f"| – | {PAPER_STEPS / SB3_REFERENCE_BETA / 60:.0f} min |",
        "",
    ]
    if sb3 is not None:
        lines.append(
            f"Ratio ours / SB3 (measured, same machine, same time): wall **{ours['median'] / sb3['rate']:.1f}×**, "
            f"CPU **{ours['cpu_median'] / sb3['cpu_rate']:.1f}×**.  "
        )
    lines.append(
        f"Ratio ours / SB3-with-Beta reference figure: wall {ours['median'] / SB3_REFERENCE_BETA:.1f}×, "
        f"CPU {ours['cpu_median'] / SB3_REFERENCE_BETA:.1f}× (target ≥ 3×)."
    )
    lines += [
        "",
        f"Per iteration (median run): rollout {ours['rollout_ms']:.1f} ms (20 batched env steps, policy forward, "
        f"Beta sampling, GAE), update {ours['update_ms']:.1f} ms.",
        "",
        "## One gradient step, minibatch 250 (loss + gradient + Adam)",
        "",
        "| engine | µs / step, wall | µs / step, CPU (all threads) |",
        "|---|---|---|",
        *(f"| {k} | {w:,.0f} | {c:,.0f} |" for k, (w, c) in steps.items()),
        "",
        "The numpy update (hand-written backward pass, one flat parameter vector, fused first layer) is what",
        "the trainer uses: at this size the cost is per-operation overhead, which numpy keeps lower than",
        "torch's autograd and optimizer machinery; and it needs no torch at run time. One BLAS thread is",
        "faster than two for these matrix sizes (thread hand-off costs more than the split saves).",
    ]
    RESULTS.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    sys.stdout.flush()


if __name__ == "__main__":
    main()
