"""The PPO trainer (paper §3.3 and Appendix B, DIGEST §6): one loop, read top to bottom.

Each iteration
  1. collects ``timesteps_per_update`` (750) transitions from ``n_envs`` slots of a batched
     environment as windows of ``gae_horizon`` (T = 20) steps, actions sampled from the Beta
     policy; 750 = 37 windows of 20 + one of 10 (38 slots; the last slot's final 10 steps are
     stepped but not trained on — see docs/ppo.md);
  2. computes truncated GAE per window, bootstrapped from V at the window end;
  3. runs ``epochs`` passes of minibatch (250) Adam steps on the clipped PPO loss, the
     learning rate decaying exponentially from ``learning_rate`` to
     ``learning_rate·lr_final_frac`` over ``iterations``;
  4. every ``eval_every`` iterations, evaluates the deterministic policy (Beta mean) on the
     test episodes: average reward, alarms, energy.

Outputs in ``out_dir``: ``curves.csv`` and ``curves.png`` (training curves), ``checkpoint.pkl``
(the latest; also ``checkpoints/iter_NNNNNN.pkl``), ``policy/`` (the artifact of ``policy.py``,
with ``reward.json``: the :class:`wetwell.reward.Reward` the environment paid, which the
service logs) and ``train.json`` (the run summary, the reward too). An environment trained
under the deployed supervisor's limits (``EnvConfig.supervisor``, ``wetwell train --supervised``)
has them recorded in ``train.json`` and ``policy/policy.json`` (``supervisor``; null: none). A run resumed from a checkpoint continues bit-identically:
the checkpoint holds parameters, Adam state, observation statistics, every RNG state and the
environment's own state; the learning rate is a function of the iteration number.
"""

from __future__ import annotations

import csv
import json
import math
import os
import pickle
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from threadpoolctl import threadpool_limits

from wetwell.control.ppo.distribution import (
    beta_entropy,
    beta_mean,
    beta_params,
    beta_sample,
    head_log_prob,
    log_actions,
)
from wetwell.control.ppo.gae import truncated_gae
from wetwell.control.ppo.loss import Adam, LossStats, Minibatch, ppo_loss_and_grad
from wetwell.control.ppo.network import (
    Activation,
    ForwardCache,
    NetLayout,
    forward,
    normalize_obs,
    policy_forward,
)
from wetwell.control.ppo.policy import PolicyMeta, load_policy, policy_folder, save_policy
from wetwell.control.ppo.protocol import BatchedEnv, EvalEnv, EvalStats
from wetwell.errors import ConfigError
from wetwell.reward import REWARD_JSON, RewardWeights, save_reward

CHECKPOINT_FORMAT = 1
Array = npt.NDArray[np.floating]


class PPOConfig(BaseModel):
    """Training configuration; defaults are the paper's Appendix B unless marked *ours*."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    iterations: int = Field(15_000, ge=1, description="PPO iterations (updates)")
    timesteps_per_update: int = Field(750, ge=1, description="transitions per update")
    gae_horizon: int = Field(20, ge=1, description="T: GAE window = forecast horizon [steps]")
    minibatch_size: int = Field(250, ge=1, description="transitions per gradient step")
    epochs: int = Field(10, ge=1, description="*ours*: passes over each batch (paper silent)")
    learning_rate: float = Field(1.5e-4, gt=0, description="Adam step size at iteration 0")
    lr_final_frac: float = Field(0.1, gt=0, le=1, description="*ours*: lr at the end / lr at the start")
    ent_coef: float = Field(0.0, ge=0, description="entropy bonus coefficient")
    clip: float = Field(0.2, gt=0, lt=1, description="PPO clip parameter ε")
    gamma: float = Field(0.99, gt=0, le=1, description="discount γ")
    lam: float = Field(0.95, ge=0, le=1, description="GAE λ (the paper's δ)")
    reward_scale: float = Field(600.0, gt=0, description="raw reward is divided by this")
    reward: RewardWeights = RewardWeights()
    hidden: tuple[int, ...] = Field(
        (64, 64), min_length=1, description="hidden sizes of the policy net (and of the value net by default)"
    )
    hidden_vf: tuple[int, ...] | None = Field(
        None, description="*ours*: the value net's hidden sizes, same depth (None: hidden)"
    )
    activation: Activation = Field("relu", description="hidden-layer activation (the paper: ReLU)")
    vf_coef: float = Field(1.0, ge=0, description="*ours*: value-loss weight (baselines PPO1: 1)")
    max_grad_norm: float | None = Field(
        None, gt=0, description="*ours*: global gradient-norm clip; None = off"
    )
    normalize_advantage: bool = Field(True, description="*ours*: standardise advantages per batch")
    normalize_obs: bool = Field(True, description="*ours*: running mean/std of observations")
    obs_clip: float = Field(5.0, gt=0, description="*ours*: clip of normalised observations")
    seed: int = Field(0, ge=0)
    eval_every: int = Field(10, ge=1, description="*ours*: iterations between evaluations")
    checkpoint_every: int = Field(500, ge=1, description="iterations between checkpoints")
    keep_checkpoints: int = Field(3, ge=1, description="numbered checkpoints kept")
    dtype: Literal["float32", "float64"] = Field("float32", description="network arithmetic")
    blas_threads: int = Field(1, ge=1, description="BLAS threads; 1 is fastest at this size")

    @model_validator(mode="after")
    def _check(self) -> PPOConfig:
        if self.hidden_vf is not None and len(self.hidden_vf) != len(self.hidden):
            raise ValueError(
                f"hidden_vf {list(self.hidden_vf)} must have the depth of hidden {list(self.hidden)}"
            )
        if self.minibatch_size > self.timesteps_per_update:
            raise ValueError(
                f"minibatch_size ({self.minibatch_size}) exceeds timesteps_per_update ({self.timesteps_per_update})"
            )
        return self

    @property
    def n_envs(self) -> int:
        """Parallel slots: ⌈timesteps_per_update / gae_horizon⌉ windows per update."""
        return math.ceil(self.timesteps_per_update / self.gae_horizon)

    @classmethod
    def from_yaml(cls, path: str | Path, overrides: dict[str, Any] | None = None) -> PPOConfig:
        """Read a YAML config (keys as the fields; ``reward:`` nested) and apply ``overrides``."""
        p = Path(path)
        if not p.is_file():
            raise ConfigError(f"{p}: training config not found")
        try:
            data = yaml.safe_load(p.read_text()) or {}
        except yaml.YAMLError as err:
            raise ConfigError(f"{p}: not valid YAML: {err}") from None
        if not isinstance(data, dict):
            raise ConfigError(f"{p}: expected a mapping of PPOConfig fields, got {type(data).__name__}")
        return cls.validated({**data, **(overrides or {})}, str(p))

    @classmethod
    def validated(cls, data: dict[str, Any], source: str = "<config>") -> PPOConfig:
        """Validate ``data`` (dotted keys like ``reward.c2`` allowed) or raise :class:`ConfigError`."""
        nested: dict[str, Any] = {}
        for key, value in data.items():
            if "." in key:
                head, tail = key.split(".", 1)
                nested.setdefault(head, {})[tail] = value
            else:
                nested[key] = value if not isinstance(value, dict) else {**nested.get(key, {}), **value}
        try:
            return cls.model_validate(nested)
        except ValidationError as err:
            lines = [f"{source}: invalid PPO config ({err.error_count()} problem(s))"]
            for e in err.errors():
                loc = ".".join(str(x) for x in e["loc"]) or "(top level)"
                msg = "unknown key; see docs/ppo.md" if e["type"] == "extra_forbidden" else e["msg"]
                lines.append(f"  - {loc} = {e.get('input')!r}: {msg}")
            raise ConfigError("\n".join(lines)) from None


@dataclass(frozen=True)
class TrainResult:
    """What a training run produced and how fast (timings exclude nothing but start-up)."""

    out_dir: Path
    iterations: int
    env_steps: int
    wall_s: float
    rollout_s: float
    update_s: float
    eval_s: float
    cpu_s: float
    policy_dir: Path
    curves_csv: Path
    final_eval: EvalStats | None

    @property
    def steps_per_s(self) -> float:
        """Trained transitions per second of rollout + update (evaluation excluded)."""
        return self.env_steps / max(self.rollout_s + self.update_s, 1e-9)

    @property
    def steps_per_cpu_s(self) -> float:
        """Trained transitions per CPU-second of rollout + update: what one idle core reaches
        (the loop is single-threaded), insensitive to other load on a shared machine."""
        return self.env_steps / max(self.cpu_s, 1e-9)


class RunningMeanStd:
    """Mean and variance of observations over all rollouts so far (parallel Welford update).

    ``count`` is one number, or one per column (a warm start from a policy that read fewer
    columns: :func:`_warm_start`).
    """

    def __init__(self, obs: npt.NDArray[np.floating]):
        x = obs.astype(np.float64)
        self.mean, self.var = x.mean(axis=0), x.var(axis=0)
        self.count: float | npt.NDArray[np.float64] = float(len(x))

    def update(self, obs: npt.NDArray[np.floating]) -> None:
        x = obs.astype(np.float64)
        n = float(len(x))
        # x.mean(axis=0) and x.var(axis=0), the same operations in the same order (bit-identical)
        # without var's second pass for the mean
        mean_b = x.sum(axis=0) / len(x)
        x -= mean_b
        np.multiply(x, x, out=x)
        var_b = x.sum(axis=0) / len(x)
        total = self.count + n
        delta = mean_b - self.mean
        self.mean = self.mean + delta * n / total
        self.var = (self.var * self.count + var_b * n + delta**2 * self.count * n / total) / total
        self.count = total


CURVE_COLUMNS = (
    "iteration",
    "env_steps",
    "lr",
    "train_reward",
    "episodes_ended",
    "alarms_train",
    "policy_loss",
    "value_loss",
    "approx_kl",
    "clip_frac",
    "entropy",
    "eval_reward",
    "eval_alarms",
    "eval_energy_kwh",
)


def train(
    env: BatchedEnv,
    eval_env: EvalEnv | None,
    config: PPOConfig,
    out_dir: str | Path,
    progress: bool = True,
    resume: bool | str | Path = False,
    stop_after: int | None = None,
    init_policy: str | Path | None = None,
) -> TrainResult:
    """Train a Beta-policy PPO controller on ``env``; see the module docstring.

    ``env.n_envs`` must equal ``config.n_envs``. ``resume=True`` continues from
    ``out_dir/checkpoint.pkl`` (or from the checkpoint file given); ``stop_after`` ends the call
    after that many iterations in total, like an interruption (tests use it).
    ``init_policy`` (a policy folder, :func:`~wetwell.control.ppo.policy.save_policy`) starts a
    fresh run from that policy's weights and observation normalisation (continuous learning; or
    a policy reading a subset of the inputs, e.g. the agent without forecasts, whose missing
    inputs start at zero weight: :func:`_warm_start`); the value network starts fresh, as the
    artifact does not hold it. Ignored when resuming.
    """
    cfg = config
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    _check_env(env, eval_env, cfg)
    dtype = np.dtype(cfg.dtype)
    n_envs, horizon = cfg.n_envs, cfg.gae_horizon
    layout = NetLayout(
        env.obs_dim,
        env.act_dim,
        tuple(cfg.hidden),
        None if cfg.hidden_vf is None else tuple(cfg.hidden_vf),
        cfg.activation,
    )

    # Three independent streams from one seed: initial weights, the trainer (Beta samples and
    # minibatch order), and the environment (episode choice, initial level).
    seed_init, seed_train, seed_env = np.random.SeedSequence(cfg.seed).spawn(3)
    rng = np.random.default_rng(seed_train)
    params = layout.init(np.random.default_rng(seed_init), dtype)
    grad = np.zeros_like(params)
    adam = Adam(layout.size, dtype)
    p_views, g_views = layout.views(params), layout.views(grad)
    obs_raw = env.reset(np.random.default_rng(seed_env))
    obs_rms = RunningMeanStd(obs_raw)
    history: list[dict[str, float]] = []
    start_iter = 0
    if init_policy is not None and not resume:
        _warm_start(Path(init_policy), env, cfg, layout, params, obs_rms)
    if resume:
        ckpt_path = out / "checkpoint.pkl" if resume is True else Path(resume)
        ckpt = _load_checkpoint(ckpt_path, cfg)
        params[:] = ckpt["params"]
        adam.m[:], adam.v[:], adam.t = ckpt["adam_m"], ckpt["adam_v"], ckpt["adam_t"]
        obs_rms.mean, obs_rms.var, obs_rms.count = ckpt["obs_rms"]
        rng.bit_generator.state = ckpt["rng"]
        env.set_state(ckpt["env_state"])
        obs_raw = ckpt["last_obs"]
        history = ckpt["history"]
        start_iter = ckpt["iteration"]

    # The 750 trained transitions: full windows from slots 0..n-2, a shorter one from the last.
    last_len = cfg.timesteps_per_update - (n_envs - 1) * horizon
    keep = np.ones((horizon, n_envs), dtype=bool)
    keep[last_len:, n_envs - 1] = False
    keep_idx = np.flatnonzero(keep.ravel())
    window_end = np.zeros((horizon, n_envs), dtype=bool)
    window_end[last_len - 1, n_envs - 1] = True

    buf_obs = np.zeros((horizon, n_envs, env.obs_dim), dtype=dtype)
    buf_raw = np.zeros((horizon, n_envs, env.obs_dim), dtype=np.float64)
    buf_act = np.zeros((horizon, n_envs, env.act_dim), dtype=dtype)
    buf_z = np.zeros((horizon, n_envs, 2 * env.act_dim), dtype=dtype)  # the Beta head of each action
    buf_val, buf_next_val, buf_rew = (np.zeros((horizon, n_envs), dtype=dtype) for _ in range(3))
    buf_term, buf_end = np.zeros((horizon, n_envs), dtype=bool), np.zeros((horizon, n_envs), dtype=bool)
    # Network buffers reused step after step: one for the rollout's n_envs rows, one per minibatch size.
    roll_cache = ForwardCache(layout, n_envs, dtype)
    mb_caches: dict[int, ForwardCache] = {}
    obs_scale = {"mean": np.zeros(env.obs_dim, dtype), "std": np.ones(env.obs_dim, dtype)}

    def refresh_obs_scale() -> None:
        # The statistics change only after an update: computed once per iteration, not per step.
        obs_scale["mean"] = obs_rms.mean.astype(dtype)
        obs_scale["std"] = np.sqrt(obs_rms.var + 1e-8).astype(dtype)

    def norm(x: Array) -> Array:
        if not cfg.normalize_obs:
            return x.astype(dtype)
        return normalize_obs(x, obs_scale["mean"], obs_scale["std"], cfg.obs_clip)

    def deterministic_policy(x: Array) -> Array:
        return beta_mean(
            *beta_params(policy_forward(layout.policy_weights(params), norm(x), layout.activation))
        )

    t_roll = t_upd = t_eval = t_cpu = 0.0
    t_start = time.perf_counter()
    final_eval: EvalStats | None = None
    end_iter = cfg.iterations if stop_after is None else min(cfg.iterations, stop_after)
    bar = _Progress(cfg.iterations, start_iter, enabled=progress)
    with threadpool_limits(limits=cfg.blas_threads, user_api="blas"), bar:
        for it in range(start_iter, end_iter):
            lr = cfg.learning_rate * cfg.lr_final_frac ** (it / cfg.iterations)

            # ---- 1. rollout: T steps of n_envs slots, stochastic Beta actions
            t0, c0 = time.perf_counter(), time.process_time()
            refresh_obs_scale()
            for t in range(horizon):
                x = norm(obs_raw)
                z, v, _ = forward(layout, p_views, x, roll_cache)
                action = beta_sample(rng, *beta_params(z))
                obs_next, reward, term, trunc, info = env.step(action)
                buf_raw[t], buf_obs[t], buf_act[t], buf_val[t], buf_z[t] = obs_raw, x, action, v, z
                buf_rew[t] = reward / cfg.reward_scale
                buf_term[t], buf_end[t] = term, term | trunc
                if trunc.any():  # bootstrap a time-limit end from the obs before the auto-reset
                    _, v_final, _ = forward(layout, p_views, norm(info["final_obs"][trunc]))
                    buf_next_val[t, trunc] = v_final
                obs_raw = obs_next
            _, v_boot, _ = forward(layout, p_views, norm(obs_raw))
            # next value of row t is V of row t+1 (same episode), the bootstrap at the window end
            cont = ~buf_end
            buf_next_val[:-1][cont[:-1]] = buf_val[1:][cont[:-1]]
            buf_next_val[-1][cont[-1]] = v_boot[cont[-1]]

            # ---- 2. truncated GAE, then the batch of exactly timesteps_per_update transitions
            adv, ret = truncated_gae(
                buf_rew, buf_val, buf_next_val, buf_term, buf_end | window_end, cfg.gamma, cfg.lam
            )
            # log π_old of every collected action in one call, by the same function as the update's
            all_act = buf_act.reshape(-1, env.act_dim)
            all_logx = log_actions(all_act)
            all_logp, _, all_ab = head_log_prob(buf_z.reshape(-1, 2 * env.act_dim), all_act, all_logx)
            b_obs = buf_obs.reshape(-1, env.obs_dim)[keep_idx]
            # the action logs are kept (2·A, n), the layout head_log_prob reads without a copy
            b_act, b_logx_t = all_act[keep_idx], all_logx.T[:, keep_idx]
            b_logp, b_ret, b_adv = all_logp[keep_idx], ret.ravel()[keep_idx], adv.ravel()[keep_idx]
            if cfg.normalize_advantage:
                b_adv = ((b_adv - b_adv.mean()) / (b_adv.std() + 1e-8)).astype(dtype)
            t1 = time.perf_counter()

            # ---- 3. epochs of minibatch Adam steps on the clipped loss
            n = len(keep_idx)
            stats: list[LossStats] = []
            for _ in range(cfg.epochs):
                perm = rng.permutation(n)
                # one gather per epoch; the minibatches are then contiguous slices of it
                e_obs, e_act, e_logp, e_adv, e_ret = (a[perm] for a in (b_obs, b_act, b_logp, b_adv, b_ret))
                e_logx_t = b_logx_t[:, perm]
                for s in range(0, n, cfg.minibatch_size):
                    r = slice(s, s + cfg.minibatch_size)
                    mb = Minibatch(e_obs[r], e_act[r], e_logp[r], e_adv[r], e_ret[r], e_logx_t[:, r].T)
                    size = mb.obs.shape[0]
                    if size not in mb_caches:
                        mb_caches[size] = ForwardCache(layout, size, dtype)
                    stats.append(
                        ppo_loss_and_grad(
                            layout, p_views, mb, cfg.clip, cfg.vf_coef, cfg.ent_coef, g_views, mb_caches[size]
                        )
                    )
                    if cfg.max_grad_norm is not None:
                        gn = float(np.sqrt(np.dot(grad, grad)))
                        if gn > cfg.max_grad_norm:
                            grad *= cfg.max_grad_norm / gn
                    adam.step(params, grad, lr)
            if cfg.normalize_obs:  # statistics for the NEXT rollout: this batch's ratios stay exact
                obs_rms.update(buf_raw.reshape(-1, env.obs_dim)[keep_idx])
            t2 = time.perf_counter()
            t_cpu += time.process_time() - c0
            t_roll += t1 - t0
            t_upd += t2 - t1

            # ---- 4. deterministic evaluation on the test episodes
            row: dict[str, float] = {
                "iteration": it + 1,
                "env_steps": (it + 1) * n,
                "lr": lr,
                "train_reward": float(buf_rew.ravel()[keep_idx].mean() * cfg.reward_scale),
                "episodes_ended": int(buf_end.sum()),
                "alarms_train": int(buf_term.sum()),
                "policy_loss": float(np.mean([s.policy_loss for s in stats])),
                "value_loss": float(np.mean([s.value_loss for s in stats])),
                "approx_kl": stats[-1].approx_kl,
                "clip_frac": float(np.mean([s.clip_frac for s in stats])),
                "entropy": float(
                    beta_entropy(all_ab[:, : env.act_dim], all_ab[:, env.act_dim :]).sum(axis=-1).mean()
                ),
                "eval_reward": math.nan,
                "eval_alarms": math.nan,
                "eval_energy_kwh": math.nan,
            }
            if eval_env is not None and ((it + 1) % cfg.eval_every == 0 or it + 1 == cfg.iterations):
                final_eval = eval_env.evaluate(deterministic_policy)
                row.update(
                    eval_reward=final_eval.reward,
                    eval_alarms=final_eval.alarms,
                    eval_energy_kwh=final_eval.energy_kwh,
                )
                t_eval += time.perf_counter() - t2
            history.append(row)
            bar.update(row)

            if (it + 1) % cfg.checkpoint_every == 0 or it + 1 == end_iter:
                ckpt = {
                    "format": CHECKPOINT_FORMAT,
                    "config": cfg.model_dump(mode="json"),
                    "iteration": it + 1,
                    "params": params.copy(),
                    "adam_m": adam.m.copy(),
                    "adam_v": adam.v.copy(),
                    "adam_t": adam.t,
                    "obs_rms": (obs_rms.mean.copy(), obs_rms.var.copy(), obs_rms.count),
                    "rng": rng.bit_generator.state,
                    "env_state": env.get_state(),
                    "last_obs": obs_raw.copy(),
                    "history": [dict(r) for r in history],
                }
                _save_checkpoint(out, ckpt, it + 1, cfg.keep_checkpoints)
                write_curves(out / "curves.csv", history)

    wall = time.perf_counter() - t_start
    std = np.sqrt(obs_rms.var + 1e-8) if cfg.normalize_obs else np.ones(env.obs_dim)
    mean = obs_rms.mean if cfg.normalize_obs else np.zeros(env.obs_dim)
    st = env.station
    meta = PolicyMeta(
        station_name=st.name,
        n_pumps=st.n_pumps,
        step_s=st.step_s,
        obs_names=tuple(env.obs_names),
        hidden=tuple(cfg.hidden),
        obs_clip=cfg.obs_clip if cfg.normalize_obs else math.inf,
        config=cfg.model_dump(mode="json"),
        activation=layout.activation,
        hidden_vf=layout.vf_hidden,
    )
    weights = {k: np.array(v, dtype=np.float64) for k, v in layout.policy_weights(params).items()}
    policy_dir = save_policy(out / "policy", weights, mean.astype(np.float64), std.astype(np.float64), meta)
    env_reward = getattr(env, "reward", None)  # the BatchedEnv contract leaves it optional
    if env_reward is not None:
        save_reward(policy_dir, env_reward)
    curves = write_curves(out / "curves.csv", history)
    plot_curves(out / "curves.png", history)
    done_iters = len(history)
    result = TrainResult(
        out_dir=out,
        iterations=done_iters,
        env_steps=done_iters * len(keep_idx),
        wall_s=wall,
        rollout_s=t_roll,
        update_s=t_upd,
        eval_s=t_eval,
        cpu_s=t_cpu,
        policy_dir=policy_dir,
        curves_csv=curves,
        final_eval=final_eval,
    )
    summary = {k: str(v) if isinstance(v, Path) else v for k, v in asdict(result).items()}
    summary["steps_per_s_this_call"] = (done_iters - start_iter) * len(keep_idx) / max(t_roll + t_upd, 1e-9)
    summary["reward"] = None if env_reward is None else env_reward.to_dict()
    summary["reward_file"] = None if env_reward is None else str(policy_dir / REWARD_JSON)
    summary["supervisor"] = _record_supervisor(policy_dir, env)
    summary["init_policy"] = None if init_policy is None or resume else str(init_policy)
    (out / "train.json").write_text(json.dumps(summary, indent=2, default=str))
    return result


# ---------------------------------------------------------------- helpers


def _record_supervisor(policy_dir: Path, env: BatchedEnv) -> dict[str, Any] | None:
    """The supervisor limits the env shaped the actions by (None: none), also written into policy.json.

    A top-level ``supervisor`` key of ``policy.json``: its ``config`` stays the PPOConfig that
    fine-tuning reads back.
    """
    limits = getattr(env, "supervisor", None)  # the BatchedEnv contract leaves it optional
    doc = None if limits is None else limits.model_dump(mode="json")
    meta = policy_dir / "policy.json"
    policy_doc = json.loads(meta.read_text())
    policy_doc["supervisor"] = doc
    tmp = meta.with_name(f".{meta.name}.tmp")
    tmp.write_text(json.dumps(policy_doc, indent=2))
    os.replace(tmp, meta)
    return doc


def _check_env(env: BatchedEnv, eval_env: EvalEnv | None, cfg: PPOConfig) -> None:
    if env.n_envs != cfg.n_envs:
        raise ConfigError(
            f"environment has n_envs={env.n_envs}, the config needs {cfg.n_envs} "
            f"(= ceil(timesteps_per_update {cfg.timesteps_per_update} / gae_horizon {cfg.gae_horizon})); "
            "build the environment with n_envs=config.n_envs"
        )
    if env.act_dim != env.station.n_pumps:
        raise ConfigError(
            f"environment act_dim={env.act_dim} but station {env.station.name!r} has {env.station.n_pumps} pumps"
        )
    if len(env.obs_names) != env.obs_dim:
        raise ConfigError(f"environment obs_names has {len(env.obs_names)} names for obs_dim={env.obs_dim}")
    if eval_env is not None and tuple(eval_env.obs_names) != tuple(env.obs_names):
        raise ConfigError(
            "evaluation and training environments have different observation layouts (obs_names)"
        )


def _warm_start(
    path: Path, env: BatchedEnv, cfg: PPOConfig, layout: NetLayout, params: Array, obs_rms: RunningMeanStd
) -> None:
    """Copy a saved policy's weights into ``params`` and its normalisation into ``obs_rms``.

    The saved policy may read a subset of this run's inputs (e.g. the agent without forecasts,
    for an agent with them): its columns are found by name, the first layer's rows of the other
    columns start at zero — at iteration 0 the policy acts exactly as the saved one — and their
    normalisation is estimated from the rollouts as in a fresh run (a count per column).
    """
    policy = load_policy(policy_folder(path), station=env.station)
    if tuple(policy.meta.hidden) != tuple(cfg.hidden) or policy.meta.activation != cfg.activation:
        raise ConfigError(
            f"{path}: policy network {list(policy.meta.hidden)} {policy.meta.activation} differs from the "
            f"config's {list(cfg.hidden)} {cfg.activation}; set hidden and activation to the policy's"
        )
    if math.isfinite(policy.meta.obs_clip) != cfg.normalize_obs:
        raise ConfigError(
            f"{path}: policy obs_clip={policy.meta.obs_clip} but config normalize_obs={cfg.normalize_obs}; "
            "use the normalisation the policy was trained with"
        )
    names = tuple(env.obs_names)
    saved = tuple(policy.meta.obs_names)
    missing = [n for n in saved if n not in names]
    if missing or len(set(saved)) != len(saved):
        raise ConfigError(
            f"{path}: the policy reads {len(missing)} input(s) this run's observation does not have "
            f"({missing[:3]}); start from a policy whose inputs are this run's, or a subset of them"
        )
    cols = np.array([names.index(n) for n in saved], dtype=int)
    for name, view in layout.policy_weights(params).items():
        if name == "pi_w0":
            view[...] = 0.0
            view[cols, :] = policy.weights[name]
        else:
            view[...] = policy.weights[name]
    # A large pseudo-count on the saved columns: their normalisation stays (nearly) fixed, so the
    # policy's behaviour at iteration 0 is the saved policy's and drifts only with its own updates.
    count = np.full(len(names), float(obs_rms.count))
    obs_rms.mean[cols] = policy.obs_mean.astype(np.float64)
    obs_rms.var[cols] = policy.obs_std.astype(np.float64) ** 2
    count[cols] = 1e6
    obs_rms.count = count if len(cols) < len(names) else 1e6


def _save_checkpoint(out: Path, ckpt: dict[str, Any], iteration: int, keep: int) -> None:
    folder = out / "checkpoints"
    folder.mkdir(exist_ok=True)
    blob = pickle.dumps(ckpt, protocol=pickle.HIGHEST_PROTOCOL)
    for path in (folder / f"iter_{iteration:06d}.pkl", out / "checkpoint.pkl"):
        tmp = path.with_suffix(".tmp")
        tmp.write_bytes(blob)
        os.replace(tmp, path)  # atomic: an interruption never leaves half a checkpoint
    for old in sorted(folder.glob("iter_*.pkl"))[:-keep]:
        old.unlink()


def _load_checkpoint(path: Path, cfg: PPOConfig) -> dict[str, Any]:
    """Read a checkpoint (a trusted local pickle written by :func:`train`) and check its config."""
    if not path.is_file():
        raise ConfigError(f"{path}: no checkpoint to resume from; start without --resume")
    ckpt: dict[str, Any] = pickle.loads(path.read_bytes())
    if ckpt.get("format") != CHECKPOINT_FORMAT:
        raise ConfigError(f"{path}: checkpoint format {ckpt.get('format')}, expected {CHECKPOINT_FORMAT}")
    saved, now = ckpt["config"], cfg.model_dump(mode="json")
    diff = sorted(k for k in set(saved) | set(now) if saved.get(k) != now.get(k))
    if diff:
        shown = ", ".join(f"{k}: checkpoint {saved.get(k)!r} vs now {now.get(k)!r}" for k in diff[:4])
        raise ConfigError(
            f"{path}: cannot resume with a different config ({shown}); resume with the run's config"
        )
    return ckpt


def write_curves(path: Path, history: list[dict[str, float]]) -> Path:
    """One row per iteration, columns :data:`CURVE_COLUMNS` (NaN where not evaluated)."""
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CURVE_COLUMNS)
        w.writeheader()
        w.writerows(history)
    return path


def plot_curves(path: Path, history: list[dict[str, float]]) -> Path:
    """Training reward, evaluation reward, alarms and energy against iteration."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    it = np.array([r["iteration"] for r in history])
    fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
    # Fixed margins: tight_layout would draw the figure once more (a third of the plot's time).
    fig.subplots_adjust(left=0.095, right=0.985, bottom=0.09, top=0.97, wspace=0.28, hspace=0.08)
    panels = (
        ("train_reward", "train reward / step"),
        ("eval_reward", "eval reward / step"),
        ("eval_alarms", "eval alarms [records]"),
        ("eval_energy_kwh", "eval energy [kWh]"),
    )
    for ax, (key, label) in zip(axes.ravel(), panels, strict=True):
        y = np.array([r[key] for r in history], dtype=float)
        ok = ~np.isnan(y)
        ax.plot(it[ok], y[ok], lw=0.8)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        # at most 5 ticks per axis: tick layout is most of the plot's time (~45 ms saved)
        ax.xaxis.set_major_locator(MaxNLocator(4))
        ax.yaxis.set_major_locator(MaxNLocator(4))
    for ax in axes[-1]:
        ax.set_xlabel("iteration")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


class _Progress:
    """A rich progress bar with iteration, reward, alarms and energy; silent when disabled."""

    def __init__(self, total: int, done: int, enabled: bool):
        self.enabled = enabled
        self._last_eval = "eval: –"
        if enabled:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

            self._p = Progress(
                TextColumn("PPO"),
                BarColumn(),
                MofNCompleteColumn(),
                TimeRemainingColumn(),
                TextColumn("{task.fields[info]}"),
                refresh_per_second=4,
            )
            self._task = self._p.add_task("train", total=total, completed=done, info="")

    def __enter__(self) -> _Progress:
        if self.enabled:
            self._p.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        if self.enabled:
            self._p.__exit__(None, None, None)

    def update(self, row: dict[str, float]) -> None:
        if not self.enabled:
            return
        if not math.isnan(row["eval_reward"]):
            self._last_eval = (
                f"eval: reward {row['eval_reward']:.3f} alarms {row['eval_alarms']:.0f} "
                f"energy {row['eval_energy_kwh'] / 1000:.1f} MWh"
            )
        info = f"train reward {row['train_reward']:.3f} | {self._last_eval}"
        self._p.update(self._task, completed=int(row["iteration"]), info=info)
