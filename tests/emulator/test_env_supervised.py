"""Training under the deployed supervisor (``EnvConfig.supervisor``): the environment sends what
``SafetySupervisor`` would send, and without it the environment is the emulator's step as it was."""

from __future__ import annotations

import json

import numpy as np
from typer.testing import CliRunner

from wetwell.cli import app
from wetwell.control.base import Observation
from wetwell.control.rules import RuleController
from wetwell.control.safety import SafetyLimits, SafetySupervisor
from wetwell.emulator.env import BatchedWetWellEnv, EmulatorCore, EnvConfig, EvalWetWellEnv
from wetwell.emulator.episodes import load_bank
from wetwell.emulator.model import load_emulator

LIMITS = SafetyLimits()


def _core(fitted, n, supervisor, split="test"):
    emu = load_emulator(fitted.model_dir)
    bank = load_bank(fitted.data_dir, emu.station, "none").select(split)
    cfg = EnvConfig(terminate_on_alarm=False, initial_level="recorded", supervisor=supervisor)
    return emu, bank, EmulatorCore(emu, bank, cfg, n)


def test_a_swinging_agent_is_rate_limited_as_the_supervisor_sends_it(fitted):
    """Agent low ↔ 1 every step: per slot, a SafetySupervisor on the same observations is the reference."""
    n = 3
    emu, bank, core = _core(fitted, n, LIMITS)
    core.start(np.ones(n, dtype=bool), None, episode=np.arange(n) % bank.n_episodes)
    st = core.station
    rated = emu.rated_kw
    steps = int(min(120, (core.last - core.pos).min()))
    lows = (0.0, 0.2, 0.4)  # 0.2: a VFD draws more than asked (its minimum speed), the reference matters
    swing = np.array([[1.0 if (t + i) % 2 == 0 else lows[i] for i in range(n)] for t in range(steps)])
    sups = []
    for i in range(n):
        sup = SafetySupervisor(
            _Replay(np.repeat(swing[:, i : i + 1], st.n_pumps, axis=1)), RuleController(), LIMITS
        )
        sup.reset(st)
        sups.append(sup)
    compared = changed = 0
    for t in range(steps):
        online = bank.online[core.pos].copy()
        level = core.level_m.copy()
        decisions = [
            sup.decide(
                Observation(
                    step=t,
                    level_m=float(level[i]),
                    inflow_m3h=float(bank.inflow_m3h[core.pos[i]]),
                    online=online[i],
                    power_kw=core.setpoint[i] * rated,
                    freq_hz=np.zeros(st.n_pumps),
                )
            )
            for i, sup in enumerate(sups)
        ]
        action = np.repeat(swing[t][:, None], st.n_pumps, axis=1)
        core.advance(action)
        for i, d in enumerate(decisions):
            if d.fallback:
                assert np.isnan(core.sent[i]).all()  # held: the next step's limit starts from the measurement
                continue
            compared += 1
            sent = d.command.power_frac
            np.testing.assert_allclose(core.sent[i], sent, rtol=0, atol=1e-12)
            want_kw = emu.power.from_setpoint(sent[None, :], online[i : i + 1], level[i : i + 1])[0]
            np.testing.assert_allclose(
                core.setpoint[i] * rated, want_kw, rtol=1e-6
            )  # the reference divides kW by rated; the curve solve amplifies an ulp
            changed += int(not np.allclose(sent, np.where(online[i], action[i], 0.0)))
    assert compared > steps  # the policy was in charge on most steps
    assert changed > compared // 4  # and the rate limit changed what it asked


class _Replay:
    def __init__(self, rows):
        self.rows, self.k = rows, 0

    def reset(self, station):
        self.k = 0

    def act(self, obs):
        from wetwell.control.base import PumpCommand

        row = self.rows[self.k]
        self.k += 1
        return PumpCommand(power_frac=row.copy())


def test_the_high_guard_runs_every_online_pump_flat_out_and_the_low_guard_steps_down(fitted):
    n = 2
    emu, bank, core = _core(fitted, n, LIMITS)
    st = core.station
    guard_m = LIMITS.guard_m(st)
    core.start(np.ones(n, dtype=bool), None, episode=np.zeros(n, dtype=int), level_m=guard_m + 0.05)
    online = bank.online[core.pos].copy()
    level = core.level_m.copy()
    core.advance(np.zeros((n, st.n_pumps)))  # the agent asks for nothing
    want = emu.power.from_setpoint(online.astype(float), online, level)
    np.testing.assert_array_equal(core.setpoint, want / emu.rated_kw)
    assert ((core.setpoint > 0) == online).all() and online.any()
    assert core.shaper is not None and core.shaper.guards.high.all() and np.isnan(core.sent).all()

    low_m = LIMITS.low_guard_m(st)
    core.start(np.ones(n, dtype=bool), None, episode=np.zeros(n, dtype=int), level_m=low_m - 0.05)
    online = bank.online[core.pos].copy()
    level = core.level_m.copy()
    core.advance(np.ones((n, st.n_pumps)))  # the agent asks for everything
    floor = max(st.control.power_stop_frac, 1e-3)
    sent = np.where(online & st.is_vfd, floor, 0.0)  # VFDs at their minimum, the fixed-speed pump stopped
    want = emu.power.from_setpoint(sent, online, level)
    np.testing.assert_array_equal(core.setpoint, want / emu.rated_kw)
    assert not core.setpoint[:, ~st.is_vfd].any()


def test_without_a_supervisor_the_step_is_the_emulators_own(fitted):
    """``supervisor=None``: a fixed-seed rollout equals the emulator's step applied by hand."""
    n = 4
    emu, bank, core = _core(fitted, n, None)
    assert core.shaper is None
    core.start(np.ones(n, dtype=bool), None, episode=np.arange(n) % bank.n_episodes)
    rng = np.random.default_rng(11)
    level = core.level_m.copy()
    for _ in range(60):
        a = rng.random((n, core.act_dim))
        online = bank.online[core.pos]
        kw = emu.power.from_setpoint(a, online, level)
        _, h_next = emu.advance(kw, level, bank.inflow_m3h[core.pos])
        core.advance(a)
        np.testing.assert_array_equal(core.level_m, h_next)
        np.testing.assert_array_equal(core.setpoint, kw / emu.rated_kw)
        level = h_next


def test_supervised_envs_resume_bit_identically_and_evaluate_under_it(fitted):
    emu = load_emulator(fitted.model_dir)
    bank = load_bank(fitted.data_dir, emu.station, "none")
    cfg = EnvConfig.from_options(supervisor=LIMITS.model_dump(), max_episode_steps=50)
    assert cfg.supervisor == LIMITS
    env = BatchedWetWellEnv(emu, bank.select("train"), cfg, 4, seed=3)
    env.reset()
    rng = np.random.default_rng(2)
    for _ in range(30):
        env.step(rng.random((4, env.act_dim)))
    state = env.get_state()
    acts = rng.random((40, 4, env.act_dim))
    first = [env.step(a)[0] for a in acts]
    env.set_state(state)
    again = [env.step(a)[0] for a in acts]
    np.testing.assert_array_equal(np.array(first), np.array(again))

    def swing(obs):
        swing.k += 1
        return np.full((len(obs), emu.station.n_pumps), float(swing.k % 2))

    swing.k = 0
    test = bank.select("test")
    free = EvalWetWellEnv(emu, test, EnvConfig()).evaluate_detail(swing)
    swing.k = 0
    held = EvalWetWellEnv(emu, test, EnvConfig(supervisor=LIMITS)).evaluate_detail(swing)
    assert held["steps"] == free["steps"] and held["energy_kwh"] != free["energy_kwh"]


def test_cli_train_supervised_records_the_limits(fitted, tmp_path):
    from wetwell.evaluate.evaluate import deployed_limits

    runner = CliRunner()
    data = ["--data", str(fitted.data_dir), "--emulator", str(fitted.model_dir), "--forecasts", "none"]
    common = [*data, "--iterations", "2", "--no-progress", "--accept-unfit", "--set", "eval_every=1"]
    out = tmp_path / "run"
    res = runner.invoke(app, ["train", *common, "--out", str(out), "--supervised"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.output.strip().splitlines()[-1])
    assert summary["supervised"].endswith("default.tags.yaml")
    want = deployed_limits(load_emulator(fitted.model_dir).station)[0].model_dump(mode="json")
    assert json.loads((out / "train.json").read_text())["supervisor"] == want
    assert json.loads((out / "policy" / "policy.json").read_text())["supervisor"] == want

    plain = runner.invoke(app, ["train", *common, "--out", str(tmp_path / "plain")])
    assert plain.exit_code == 0, plain.output
    assert json.loads((tmp_path / "plain" / "train.json").read_text())["supervisor"] is None

    bad = runner.invoke(app, ["train", "--toy", "--supervised", "--out", str(tmp_path / "toy")])
    assert bad.exit_code == 2 and "--supervised" in bad.output and "Traceback" not in bad.output


def test_the_gymnasium_env_takes_the_supervisor_and_refuses_bad_limits(fitted):
    import pytest
    from gymnasium.utils.env_checker import check_env

    from wetwell.emulator.env import WetWellEnv
    from wetwell.errors import ConfigError

    env = WetWellEnv(fitted.data_dir, fitted.model_dir, forecasts="none", supervisor={"max_delta_frac": 0.2})
    check_env(env, skip_render_check=True)
    assert env.core.shaper is not None and env.core.shaper.limits.max_delta_frac == 0.2
    with pytest.raises(ConfigError, match="max_delta_frac"):
        EnvConfig.from_options(supervisor={"max_delta_frac": 2.0})
    with pytest.raises(ConfigError, match="guard_level_m"):  # above the station's alarm level
        WetWellEnv(fitted.data_dir, fitted.model_dir, forecasts="none", supervisor={"guard_level_m": 7.5})


def test_under_motor_limits_the_bottom_still_stops_every_pump(fitted):
    """As deployed, at or below bottom_m every pump stops, even one whose stop the motor limits hold
    (the power model draws nothing there; the low guard holds the step)."""
    from wetwell.emulator.env import make_batched_env

    limits = {"min_run_s": 3600}
    st = fitted.station.model_copy(
        update={
            "pumps": [
                p.model_copy(update={"limits": p.limits.model_copy(update=limits)})
                for p in fitted.station.pumps
            ]
        }
    )
    env = make_batched_env(
        data_dir=fitted.data_dir,
        emulator_dir=fitted.model_dir,
        forecasts="none",
        n_envs=2,
        station=st,
        terminate_on_alarm=False,
        supervisor=LIMITS,
    )
    env.reset(np.random.default_rng(1))
    core = env.core
    core.level_m[:] = 5.0
    online = core.bank.online[core.pos].copy()
    env.step(np.ones((2, st.n_pumps)))
    assert ((core.setpoint > 0) == online).all()  # started (VFDs within the rate limit)
    core.level_m[:] = 5.0
    env.step(np.zeros((2, st.n_pumps)))  # a stop before min_run_s: held at the minimum
    assert ((core.setpoint > 0) == online).all()
    core.level_m[:] = st.levels.bottom_m - 0.01
    env.step(np.zeros((2, st.n_pumps)))
    assert not core.setpoint.any() and core.shaper is not None and core.shaper.guards.low.all()
