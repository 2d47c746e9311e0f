"""Benchmark: PPO training, our trainer against Stable-Baselines3, on the learned emulator.

Both sides train on the same environment — the learned emulator of ``wetwell.emulator``
(72 observations, 5 pumps), fitted here on a simulated history (``common.build_emulator_workspace``)
— with the paper's configuration (Appendix B, DIGEST §6): 750 transitions per update,
minibatch 250, the same epochs, separate [64, 64] ReLU policy and value networks, learning
rate 1.5e-4 decaying exponentially to a tenth, γ 0.99, λ 0.95, clip 0.2, no entropy bonus,
reward / 600, observations normalised by running mean and std (clip 5). Measured, in one run,
with the two sides interleaved so that load from other jobs hits both alike:

* environment steps per second of the whole training call for a fixed number of steps (ours:
  ``train``; SB3: ``PPO.learn``), wall clock and per CPU-second, median of ``--repeats``;
* the deterministic evaluation both policies reach after those steps, on the same test
  episodes (``EvalWetWellEnv``): ours the Beta mean, SB3 ``model.predict(deterministic=True)``
  (its Gaussian mean, clipped to the action space);
* one gradient step of our numpy update against the same loss in eager torch (the choice of
  engine behind the numbers).

SB3 is used as its documentation recommends: ``MlpPolicy`` (a diagonal Gaussian with a
state-independent log-std — SB3 has no Beta policy), the actions rescaled to a symmetric
[-1, 1] box ("RL Tips and Tricks"), ``VecNormalize`` for the observations, and its ``VecEnv``
interface over the emulator's own Gymnasium vector env (``wetwell.emulator.vector``), so no
Python loop per slot. The full paper run (15k × 750 = 11.25 M steps) is extrapolated from the
measured rates. Writes ``benchmarks/results/ppo.md``.

    .venv/bin/python benchmarks/bench_ppo.py [--steps 150000] [--repeats 3] [--epochs 10]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from common import build_emulator_workspace, load_average, machine_header, write_result
from threadpoolctl import threadpool_info, threadpool_limits

from wetwell.config import default_station_path, load_station
from wetwell.control.ppo.distribution import beta_log_prob, beta_params, beta_sample, log_actions
from wetwell.control.ppo.loss import Adam, Minibatch, ppo_loss_and_grad
from wetwell.control.ppo.network import ForwardCache, NetLayout, forward
from wetwell.control.ppo.policy import load_policy
from wetwell.control.ppo.protocol import EvalStats
from wetwell.control.ppo.train import PPOConfig, train
from wetwell.emulator.env import EvalWetWellEnv, make_batched_env, make_eval_env
from wetwell.emulator.reward import reward

PAPER_STEPS = 15_000 * 750  # Appendix B
TARGET_S = 600.0  # issue 6: the full paper run in under 10 min
TARGET_RATIO = 3.0  # issue 6: at least 3× SB3's env steps/s
SB3_ENVS, SB3_STEPS = 25, 30  # 25 × 30 = 750 per update: three full minibatches of 250
FORECASTS = "probabilistic"  # the paper's main state: 72 observations with 5 pumps
NO_EVAL = EvalStats(reward=float("nan"), alarms=float("nan"), energy_kwh=float("nan"), steps=0)


@dataclass(frozen=True)
class Run:
    """One training run: its wall and CPU time [s], loop-only time [s] and where it ended."""

    steps: int
    wall_s: float
    cpu_s: float
    loop_s: float
    eval: EvalStats

    @property
    def rate(self) -> float:
        return self.steps / self.wall_s

    @property
    def cpu_rate(self) -> float:
        return self.steps / self.cpu_s


def run_ours(ws: Any, eval_env: EvalWetWellEnv | None, steps: int, epochs: int, seed: int) -> Run:
    """Our trainer (numpy, Beta policy) for ``steps`` transitions; evaluation off during training."""
    cfg = PPOConfig(
        iterations=steps // 750,
        epochs=epochs,
        seed=seed,
        eval_every=10**9,
        checkpoint_every=10**9,
        blas_threads=1,
    )
    env = make_batched_env(
        data_dir=ws.data_dir,
        emulator_dir=ws.emulator_dir,
        forecasts=FORECASTS,
        n_envs=cfg.n_envs,
        seed=seed,
        **cfg.reward.model_dump(),
    )
    with tempfile.TemporaryDirectory(prefix="bench-ppo-") as tmp:
        t, c = time.perf_counter(), time.process_time()
        res = train(env, None, cfg, tmp, progress=False)
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        policy = load_policy(res.policy_dir)
    with threadpool_limits(limits=1, user_api="blas"):
        stats = eval_env.evaluate(policy) if eval_env is not None else NO_EVAL
    return Run(res.env_steps, wall, cpu, res.rollout_s + res.update_s, stats)


def sb3_vec_env(venv: Any, reward_scale: float) -> Any:
    """SB3's ``VecEnv`` interface over a Gymnasium ``VectorEnv`` with a [0, 1] action box.

    SB3 reads a VecEnv, not a Gymnasium VectorEnv; this is the thin bridge an SB3 user writes:
    step/reset in SB3's form (``terminal_observation``, ``TimeLimit.truncated`` per slot), the
    reward divided by ``reward_scale`` like ours, and the action box rescaled to [-1, 1]
    (``u`` ↦ ``(u + 1) / 2``) as SB3's documentation recommends for continuous actions.
    """
    import gymnasium as gym
    from stable_baselines3.common.vec_env import VecEnv

    class WetWellSB3VecEnv(VecEnv):  # type: ignore[misc]
        def __init__(self) -> None:
            space = venv.single_action_space
            self._low, self._span = space.low.astype(np.float64), (space.high - space.low).astype(np.float64)
            symmetric = gym.spaces.Box(-1.0, 1.0, space.shape, np.float32)
            super().__init__(venv.num_envs, venv.single_observation_space, symmetric)
            self._seed: int | None = None
            self._actions = np.zeros((venv.num_envs, *space.shape))

        def to_env(self, u: np.ndarray) -> np.ndarray:
            """Symmetric SB3 action in [-1, 1] → set-point in the env's box."""
            return self._low + 0.5 * (np.clip(u, -1.0, 1.0) + 1.0) * self._span

        def reset(self) -> np.ndarray:
            obs, _ = venv.reset(seed=self._seed)
            self._seed = None
            return obs

        def seed(self, seed: int | None = None) -> list[int | None]:
            self._seed = seed
            return [seed] * self.num_envs

        def step_async(self, actions: np.ndarray) -> None:
            self._actions = self.to_env(actions)

        def step_wait(self) -> Any:
            obs, r, term, trunc, info = venv.step(self._actions)
            done = term | trunc
            infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
            for i in np.flatnonzero(done):
                infos[i] = {
                    "terminal_observation": info["final_obs"][i],
                    "TimeLimit.truncated": bool(trunc[i]),
                }
            return obs, (np.asarray(r) / reward_scale).astype(np.float32), done, infos

        def close(self) -> None:
            venv.close()

        def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
            return [getattr(venv, attr_name, None)] * self.num_envs

        def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
            setattr(venv, attr_name, value)

        def env_method(self, method_name: str, *args: Any, indices: Any = None, **kwargs: Any) -> list[Any]:
            return [getattr(venv, method_name)(*args, **kwargs)] * self.num_envs

        def env_is_wrapped(self, wrapper_class: Any, indices: Any = None) -> list[bool]:
            return [False] * self.num_envs

    return WetWellSB3VecEnv()


def run_sb3(ws: Any, eval_env: EvalWetWellEnv | None, steps: int, epochs: int, seed: int) -> tuple[Run, str]:
    """SB3 PPO for ``steps`` transitions (torch 1 thread, BLAS 1 thread); its distribution's name."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from wetwell.emulator.vector import WetWellVectorEnv

    cfg = PPOConfig(epochs=epochs)
    torch.set_num_threads(1)
    venv = WetWellVectorEnv(
        SB3_ENVS,
        data_dir=ws.data_dir,
        emulator_dir=ws.emulator_dir,
        forecasts=FORECASTS,
        **cfg.reward.model_dump(),
    )
    bridge = sb3_vec_env(venv, cfg.reward_scale)
    env = VecNormalize(bridge, norm_obs=True, norm_reward=False, clip_obs=cfg.obs_clip, gamma=cfg.gamma)
    lr0, frac = cfg.learning_rate, cfg.lr_final_frac
    model = PPO(
        "MlpPolicy",
        env,
        n_steps=SB3_STEPS,
        batch_size=cfg.minibatch_size,
        n_epochs=cfg.epochs,
        # SB3 calls the schedule with the remaining progress 1 → 0; ours decays lr0 → lr0·frac the same way.
        learning_rate=lambda remaining: lr0 * frac ** (1.0 - remaining),
        gamma=cfg.gamma,
        gae_lambda=cfg.lam,
        clip_range=cfg.clip,
        ent_coef=cfg.ent_coef,
        vf_coef=cfg.vf_coef,  # ours: 1.0 (SB3's default 0.5)
        max_grad_norm=1e9,  # ours clips no gradient (SB3's default 0.5)
        policy_kwargs={
            "net_arch": {"pi": list(cfg.hidden), "vf": list(cfg.hidden)},
            "activation_fn": torch.nn.ReLU,
        },
        device="cpu",
        seed=seed,
        verbose=0,
    )
    with threadpool_limits(limits=1, user_api="blas"):
        t, c = time.perf_counter(), time.process_time()
        model.learn(total_timesteps=steps)
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        env.training = False

        def policy(obs: np.ndarray) -> np.ndarray:
            u, _ = model.predict(env.normalize_obs(np.asarray(obs, dtype=np.float32)), deterministic=True)
            return np.asarray(bridge.to_env(u))

        stats = eval_env.evaluate(policy) if eval_env is not None else NO_EVAL
    dist = type(model.policy.action_dist).__name__
    return Run(int(model.num_timesteps), wall, cpu, wall, stats), dist


def recorded_stats(eval_env: EvalWetWellEnv) -> EvalStats:
    """The test episodes as recorded (the station's rules on the virtual station): reward per step, alarms."""
    b, st = eval_env.bank, eval_env.station
    rows = np.concatenate([np.arange(s, s + n - 1) for s, n in zip(b.start, b.length, strict=True)])
    cfg = PPOConfig().reward
    r = reward(b.level_m[rows + 1], b.power_kw[rows].sum(axis=1), st, cfg.r_plus, cfg.r_minus, cfg.c1, cfg.c2)
    energy = float(b.power_kw[rows].sum() * st.step_s / 3600.0)
    alarms = float(np.sum(b.level_m[rows + 1] > st.levels.alarm_m))
    return EvalStats(reward=float(r.mean()), alarms=alarms, energy_kwh=energy, steps=int(rows.size))


def _minibatch(layout: NetLayout, rng: np.random.Generator, dtype: Any) -> tuple[np.ndarray, Minibatch]:
    flat = layout.init(rng, dtype)
    obs = rng.normal(size=(250, layout.obs_dim)).astype(dtype)
    z, _, _ = forward(layout, layout.views(flat), obs)
    a, b = beta_params(z)
    act = beta_sample(rng, a, b)
    logp = beta_log_prob(act, a, b).sum(axis=1)
    adv, ret = rng.normal(size=250).astype(dtype), rng.normal(size=250).astype(dtype)
    return flat, Minibatch(obs, act, logp, adv, ret, log_actions(act))  # as the trainer builds it


def measure_update_step(obs_dim: int, act_dim: int, budget_s: float = 1.5) -> dict[str, tuple[float, float]]:
    """(wall, CPU) µs per gradient step (loss, gradient, Adam) of minibatch 250, numpy vs eager torch.

    Each variant runs at most 2000 steps or ``budget_s`` seconds.
    """
    layout = NetLayout(obs_dim, act_dim)
    out: dict[str, tuple[float, float]] = {}

    def clock(label: str, step: Callable[[], None]) -> None:
        for _ in range(20):
            step()
        t, c, k = time.perf_counter(), time.process_time(), 0
        while k < 2000 and time.perf_counter() - t < budget_s:
            step()
            k += 1
        out[label] = ((time.perf_counter() - t) / k * 1e6, (time.process_time() - c) / k * 1e6)

    for dtype in (np.float32, np.float64):
        flat, mb = _minibatch(layout, np.random.default_rng(0), dtype)
        grad = np.zeros_like(flat)
        pv, gv = layout.views(flat), layout.views(grad)
        adam = Adam(layout.size, dtype)
        cache = ForwardCache(layout, 250, dtype)  # the trainer reuses one per minibatch size

        def np_step(
            flat: Any = flat,
            grad: Any = grad,
            pv: Any = pv,
            gv: Any = gv,
            mb: Any = mb,
            adam: Any = adam,
            cache: Any = cache,
        ) -> None:
            ppo_loss_and_grad(layout, pv, mb, 0.2, 1.0, 0.0, gv, cache)
            adam.step(flat, grad, 1e-6)

        for threads in (1, 2):
            with threadpool_limits(limits=threads, user_api="blas"):
                clock(f"numpy {np.dtype(dtype).name}, {threads} BLAS thread(s)", np_step)

    import torch

    # the torch reference of the loss lives with the tests it checks (torch is a dev dependency)
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "control" / "ppo"))
    from torch_ref import torch_loss

    flat, mb = _minibatch(layout, np.random.default_rng(0), np.float32)
    for threads in (1, 2):
        torch.set_num_threads(threads)
        p = torch.tensor(flat, requires_grad=True)
        opt = torch.optim.Adam([p], lr=1e-6)
        tensors = (torch.as_tensor(x) for x in (mb.obs, mb.actions, mb.logp_old, mb.advantages, mb.returns))
        tmb = Minibatch(*tensors)  # type: ignore[arg-type]  # torch_loss reads the same fields as tensors

        def torch_step(opt: Any = opt, p: Any = p, tmb: Any = tmb) -> None:
            opt.zero_grad(set_to_none=True)
            torch_loss(layout, p, tmb, 0.2, 1.0, 0.0).backward()
            opt.step()

        clock(f"torch eager float32, {threads} thread(s)", torch_step)
    torch.set_num_threads(1)
    return out


def _verdict(ok: bool) -> str:
    return "PASS" if ok else "FAIL"


def _med(xs: list[float]) -> float:
    return float(statistics.median(xs))


def _fmt_runs(xs: list[float], fmt: str = ",.0f") -> str:
    return ", ".join(format(x, fmt) for x in xs)


def _eval_row(label: str, runs: list[EvalStats]) -> str:
    r = [s.reward for s in runs]
    return (
        f"| {label} | **{_med(r):.2f}** | {_fmt_runs(r, '.2f')} | {_med([s.alarms for s in runs]):,.0f} | "
        f"{_med([s.energy_kwh for s in runs]) / 1000:,.1f} |"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    ap.add_argument("--steps", type=int, default=150_000, help="env steps per training run (multiple of 750)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--epochs", type=int, default=PPOConfig().epochs)
    ap.add_argument("--days", type=float, default=40.0, help="simulated history the emulator is fitted on")
    ap.add_argument("--no-sb3", action="store_true", help="skip the peer (ours only)")
    ap.add_argument("--no-equal-time", action="store_true", help="skip ours' run at SB3's wall time")
    ap.add_argument("--out", type=Path, default=None, help="results file (default benchmarks/results/ppo.md)")
    args = ap.parse_args()
    steps = max(750, args.steps // 750 * 750)

    try:
        import stable_baselines3  # noqa: F401

        have_sb3 = not args.no_sb3
    except ImportError:
        have_sb3 = False

    command = (
        f".venv/bin/python benchmarks/bench_ppo.py --steps {steps} --repeats {args.repeats} "
        f"--epochs {args.epochs} --days {args.days:g}"
    )
    header = machine_header(
        "PPO training: ours vs Stable-Baselines3", command, "numpy", "torch", "stable-baselines3", "gymnasium"
    )
    station = load_station(default_station_path())
    ours: list[Run] = []
    sb3: list[Run] = []
    dist = "n/a"
    with tempfile.TemporaryDirectory(prefix="bench-ppo-ws-") as tmp:
        ws = build_emulator_workspace(station, Path(tmp), days=args.days, seed=0)
        print(f"workspace: {ws.build_s:.1f} s, {ws.n_train} train / {ws.n_test} test episodes", flush=True)
        eval_env = make_eval_env(
            data_dir=ws.data_dir,
            emulator_dir=ws.emulator_dir,
            forecasts=FORECASTS,
            **PPOConfig().reward.model_dump(),
        )
        obs_dim, act_dim = eval_env.obs_dim, eval_env.act_dim
        recorded = recorded_stats(eval_env)
        # Warm-up, not timed: first imports (matplotlib for our curve plot, torch kernels) and caches.
        run_ours(ws, None, 750, 1, seed=99)
        if have_sb3:
            run_sb3(ws, None, 750, 1, seed=99)
        for r in range(args.repeats):  # interleaved: a load spike from other jobs hits both sides
            ours.append(run_ours(ws, eval_env, steps, args.epochs, seed=r))
            print(
                f"ours  run {r}: {ours[-1].rate:,.0f} steps/s, eval reward {ours[-1].eval.reward:.2f}",
                flush=True,
            )
            if have_sb3:
                run, dist = run_sb3(ws, eval_env, steps, args.epochs, seed=r)
                sb3.append(run)
                print(
                    f"SB3   run {r}: {run.rate:,.0f} steps/s, eval reward {run.eval.reward:.2f}", flush=True
                )
        same_time: Run | None = None
        if sb3 and not args.no_equal_time:
            # What the speed buys: ours for as many steps as it does in SB3's median wall time.
            eq_steps = max(
                750, round(_med([r.wall_s for r in sb3]) * _med([r.rate for r in ours]) / 750) * 750
            )
            same_time = run_ours(ws, eval_env, eq_steps, args.epochs, seed=0)
            print(f"ours, {eq_steps:,} steps: eval reward {same_time.eval.reward:.2f}", flush=True)
    grad_steps = measure_update_step(obs_dim, act_dim)
    load_end = load_average()

    import torch

    blas = sorted({f"{i['internal_api']} {i['num_threads']}" for i in threadpool_info()})
    o_rate, o_cpu = _med([r.rate for r in ours]), _med([r.cpu_rate for r in ours])
    o_loop = _med([r.steps / r.loop_s for r in ours])
    est_s, est_cpu_s = PAPER_STEPS / o_rate, PAPER_STEPS / o_cpu
    n_upd = steps // 750
    lines = [
        header.rstrip("\n") + "  ",
        f"Load average at the end: {load_end}. Threads: ours 1 BLAS thread (`blas_threads=1`); SB3 "
        f"`torch.set_num_threads(1)` (torch reports {torch.get_num_threads()}) and 1 BLAS thread, both "
        f"set inside the timed calls (thread pools' defaults outside them: {', '.join(blas)}).",
        "",
        f"Environment: the learned emulator (`wetwell.emulator.env`, forecasts={FORECASTS!r}: {obs_dim} "
        f"observations, {act_dim} pumps), fitted on {ws.days:g} simulated days of the default station "
        f"(seed {ws.seed}; {ws.n_train} train episode(s), {ws.train_steps:,} steps; {ws.n_test} test episode(s), "
        f"{ws.test_steps:,} steps; built in {ws.build_s:.0f} s, not timed). Forecast columns are stand-ins "
        "(the recorded future intake ±5 %, `common.write_standin_forecasts`): this benchmark times the "
        "controller, not the forecast.",
        "",
        f"**Reduced size:** {steps:,} env steps per run ({n_upd} updates of 750) instead of the paper's "
        f"{PAPER_STEPS:,} (15,000 updates); the full run is extrapolated from the measured rate. "
        f"Median of {args.repeats} runs per side (seeds 0…{args.repeats - 1}), the sides interleaved.",
        "",
        "| | ours | Stable-Baselines3 |",
        "|---|---|---|",
        f"| policy | Beta per pump (α, β > 1), numpy | `MlpPolicy`, `{dist}` (state-independent log-std), torch |",
        f"| rollout | 38 slots × 20 steps (GAE windows of T = 20; 750 trained, 10 stepped only) | "
        f"{SB3_ENVS} envs × {SB3_STEPS} steps = 750 (GAE over the 30-step rollout) |",
        f"| update | {args.epochs} epochs × 3 minibatches of 250, Adam, lr 1.5e-4 → 1.5e-5 exponential | same |",
        "| networks | separate [64, 64] ReLU policy and value | same (`net_arch=dict(pi=[64, 64], vf=[64, 64])`) |",
        "| loss | clip 0.2, vf_coef 1, ent_coef 0, no grad clipping, advantages standardised | same |",
        "| observations | running mean/std, clip 5 | `VecNormalize(norm_obs=True, norm_reward=False, clip_obs=5)` |",
        "| actions | Beta sample in [0, 1] | Gaussian sample clipped to [-1, 1], rescaled to [0, 1] |",
        "| reward | raw / 600 | raw / 600 (in the VecEnv bridge) |",
        "",
    ]
    if sb3:
        s_rate, s_cpu = _med([r.rate for r in sb3]), _med([r.cpu_rate for r in sb3])
        ratio, ratio_cpu = o_rate / s_rate, o_cpu / s_cpu
        lines += [
            f"## Speed: ours / SB3 = **{ratio:.2f}×** wall ({_verdict(ratio >= TARGET_RATIO)}), "
            f"**{ratio_cpu:.2f}×** per CPU-second ({_verdict(ratio_cpu >= TARGET_RATIO)}); "
            f"target ≥ {TARGET_RATIO:g}×",
            "",
        ]
    else:
        lines += ["## Speed (peer not installed: `pip install -e .[bench]`; ours only)", ""]
    lines += [
        f"| trainer | env steps/s, wall (median) | runs | steps per CPU-s (median) | wall to {steps:,} steps [s] | "
        "full paper run (extrapolated), wall / CPU |",
        "|---|---|---|---|---|---|",
        f"| ours (`wetwell.control.ppo.train`) | **{o_rate:,.0f}** | {_fmt_runs([r.rate for r in ours])} | "
        f"{o_cpu:,.0f} | {_med([r.wall_s for r in ours]):.1f} | **{est_s / 60:.1f} min** / {est_cpu_s / 60:.1f} min |",
    ]
    if sb3:
        lines.append(
            f"| SB3 {sys.modules['stable_baselines3'].__version__} `PPO` | {s_rate:,.0f} | "
            f"{_fmt_runs([r.rate for r in sb3])} | {s_cpu:,.0f} | {_med([r.wall_s for r in sb3]):.1f} | "
            f"{PAPER_STEPS / s_rate / 60:.1f} min / {PAPER_STEPS / s_cpu / 60:.1f} min |"
        )
    else:
        lines.append("| Stable-Baselines3 PPO | peer not installed | – | – | – | – |")
    lines += [
        "",
        f"Full paper configuration ({PAPER_STEPS:,} steps) with ours, **extrapolated** from the measured "
        f"rates: **{est_s / 60:.1f} min** at the wall rate ({_verdict(est_s < TARGET_S)}), "
        f"{est_cpu_s / 60:.1f} min at the per-CPU-second rate ({_verdict(est_cpu_s < TARGET_S)}); target "
        f"< {TARGET_S / 60:.0f} min. The per-CPU-second figure is what an idle core gives (the loop is "
        "single-threaded); the wall figure carries the load of other jobs. Evaluation is extra: one deterministic pass over the test episodes per "
        "`eval_every` iterations.",
        "",
        "Timed: the whole training call (ours `train()` including the final checkpoint, policy files and "
        f"curve plot; SB3 `learn()`). Ours' rollout + update alone: {o_loop:,.0f} steps/s (median).",
        "",
        f"## Quality: deterministic evaluation after {steps:,} steps",
        "",
        f"Same {ws.n_test} test episode(s), {recorded.steps:,} steps, from the recorded initial levels, full length "
        "(`EvalWetWellEnv`). Reward: mean per step in the paper's units (+3 in the band minus "
        "0.4 × power / installed, −600 per step outside); alarms: steps ending above the alarm level.",
        "",
        "| policy | reward per step (median) | runs | alarm steps (median) | energy [MWh] (median) |",
        "|---|---|---|---|---|",
        _eval_row("ours, Beta mean", [r.eval for r in ours]),
    ]
    if sb3:
        lines.append(_eval_row("SB3, Gaussian mean (clipped)", [r.eval for r in sb3]))
    if same_time is not None:
        lines.append(
            _eval_row(
                f"ours after {same_time.steps:,} steps ≈ SB3's wall time (1 run, seed 0, lr decay over "
                f"{same_time.steps // 750} updates)",
                [same_time.eval],
            )
        )
    lines += [
        f"| recorded operation (the station's rules, real plant — a yardstick, not the emulator) | "
        f"{recorded.reward:.2f} | – | {recorded.alarms:,.0f} | {recorded.energy_kwh / 1000:,.1f} |",
        "",
    ]
    if sb3:
        o_r, s_r = [r.eval.reward for r in ours], [r.eval.reward for r in sb3]
        better = _med(o_r) >= _med(s_r)
        overlap = max(min(o_r), min(s_r)) <= min(max(o_r), max(s_r))
        lines += [
            f"After the same number of steps, {'ours reaches the higher' if better else 'SB3 reaches the higher'} "
            f"median evaluation reward{'' if better else ' (unfavourable to us, reported as measured)'}"
            f"{'; the runs of the two sides overlap, so at this size and seed count the difference is within the seed-to-seed spread' if overlap else ''}. "
            f"{n_upd} updates is far from the paper's 15,000: this row checks that speed is not bought "
            "with worse early learning, not what either trainer reaches at the end.",
            "",
        ]
    lines += [
        "## One gradient step, minibatch 250 (loss + gradient + Adam)",
        "",
        "| engine | µs / step, wall | µs / step, CPU (all threads) |",
        "|---|---|---|",
        *(f"| {k} | {w:,.0f} | {c:,.0f} |" for k, (w, c) in grad_steps.items()),
        "",
        "The trainer uses the numpy update (hand-written backward pass, one flat parameter vector,",
        "network buffers reused step after step — timed here as the trainer runs it): at [64, 64] the",
        "cost is per-operation overhead, which numpy keeps below torch's autograd and optimizer",
        "machinery, and it needs no torch at run time. One BLAS thread beats two here; on a loaded",
        "machine the 2-thread rows measure contention (the threads wait for each other), not arithmetic.",
        "",
    ]
    write_result("ppo", "\n".join(lines), args.out)


if __name__ == "__main__":
    main()
