"""The trainer on the toy tank: reproducibility, resume, outputs, the policy artifact, errors."""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from wetwell.control.ppo.policy import load_policy
from wetwell.control.ppo.toy import ToyTankEnv, ToyTankEval
from wetwell.control.ppo.train import PPOConfig, train
from wetwell.errors import ConfigError, ModelError

SMALL = dict(iterations=6, eval_every=2, checkpoint_every=3, keep_checkpoints=5, seed=7)


def _run(station, out, resume=False, stop_after=None, **over):
    cfg = PPOConfig(**{**SMALL, **over})
    env = ToyTankEnv(station, cfg.n_envs)
    ev = ToyTankEval(station, n_episodes=4, length=60)
    return train(env, ev, cfg, out, progress=False, resume=resume, stop_after=stop_after)


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_same_seed_same_curve_and_resume_is_bit_identical(station, tmp_path):
    full = _run(station, tmp_path / "a")
    again = _run(station, tmp_path / "b")
    assert _rows(full.curves_csv) == _rows(again.curves_csv)
    other = _run(station, tmp_path / "c", seed=8)
    assert _rows(other.curves_csv) != _rows(full.curves_csv)

    # Interrupt after 3 iterations, resume in a fresh process state: same weights, same curve.
    part = tmp_path / "d"
    _run(station, part, stop_after=3)
    assert len(_rows(part / "curves.csv")) == 3
    resumed = _run(station, part, resume=True)
    assert _rows(resumed.curves_csv) == _rows(full.curves_csv)
    wa = np.load(full.policy_dir / "policy.npz")
    wb = np.load(resumed.policy_dir / "policy.npz")
    for k in wa.files:
        np.testing.assert_array_equal(wa[k], wb[k])


def test_outputs_and_curve_contents(station, tmp_path):
    res = _run(station, tmp_path)
    rows = _rows(res.curves_csv)
    assert [int(r["iteration"]) for r in rows] == list(range(1, 7))
    assert int(rows[-1]["env_steps"]) == 6 * 750 == res.env_steps
    evaluated = [r for r in rows if r["eval_reward"] != "nan"]
    assert [int(r["iteration"]) for r in evaluated] == [2, 4, 6]
    lrs = [float(r["lr"]) for r in rows]
    np.testing.assert_allclose(lrs, [1.5e-4 * 0.1 ** (i / 6) for i in range(6)])  # exponential decay
    for name in ("curves.png", "checkpoint.pkl", "train.json", "policy/policy.json", "policy/policy.npz"):
        assert (tmp_path / name).is_file(), name
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == [
        "iter_000003.pkl",
        "iter_000006.pkl",
    ]
    assert json.loads((tmp_path / "train.json").read_text())["env_steps"] == 4500


def test_resume_with_another_config_is_refused(station, tmp_path):
    _run(station, tmp_path, stop_after=3)
    with pytest.raises(ConfigError, match="clip"):
        _run(station, tmp_path, resume=True, clip=0.3)


def test_policy_artifact_fits_only_its_station_and_layout(station, one_pump_station, tmp_path):
    res = _run(station, tmp_path, iterations=2, checkpoint_every=2)
    env = ToyTankEnv(station, 3)
    obs = env.reset(np.random.default_rng(0))
    policy = load_policy(res.policy_dir, station=station, obs_names=env.obs_names)
    a = policy.act(obs)
    assert a.shape == (3, station.n_pumps) and np.all((a >= 0) & (a <= 1))
    assert policy.act(obs[0]).shape == (station.n_pumps,)
    with pytest.raises(ModelError, match="5 pumps.*1 pumps"):
        load_policy(res.policy_dir, station=one_pump_station)
    with pytest.raises(ModelError, match="column 0: trained 'level_m', given 'inflow_m3h'"):
        load_policy(res.policy_dir, obs_names=("inflow_m3h",) + env.obs_names[1:])
    with pytest.raises(ModelError, match="not a policy folder"):
        load_policy(tmp_path)


def test_policy_loads_and_runs_without_torch_or_trainer(station, tmp_path):
    res = _run(station, tmp_path, iterations=2, checkpoint_every=2)
    code = (
        "import sys, time, numpy as np\n"
        "from wetwell.control.ppo.policy import load_policy\n"
        f"p = load_policy({str(res.policy_dir)!r})\n"
        "x = np.ones(p.meta.obs_dim) * 6.0\n"
        "p.act(x); t = time.perf_counter()\n"
        "for _ in range(200): p.act(x)\n"
        "dt = (time.perf_counter() - t) / 200\n"
        "bad = [m for m in ('torch', 'wetwell.control.ppo.train', 'scipy.stats') if m in sys.modules]\n"
        "print(dt, bad)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.split()
    assert out[1:] == ["[]"]
    assert float(out[0]) < 1e-3  # one observation well under 1 ms


def test_config_validation_and_env_mismatch(station, tmp_path):
    with pytest.raises(ConfigError, match="epochs"):
        PPOConfig.validated({"epochs": 0})
    with pytest.raises(ConfigError, match="unknown key"):
        PPOConfig.validated({"learnig_rate": 1e-3})
    cfg = PPOConfig.validated({"reward.c2": 0.5, "epochs": 4})
    assert cfg.reward.c2 == 0.5 and cfg.reward.c1 == 1.0 and cfg.epochs == 4
    assert PPOConfig().n_envs == 38  # ⌈750 / 20⌉
    yml = tmp_path / "ppo.yaml"
    yml.write_text("epochs: 3\nreward: {c1: 0.5, c2: 1.0}\n")
    cfg = PPOConfig.from_yaml(yml, {"seed": 4})
    assert (cfg.epochs, cfg.reward.c1, cfg.reward.c2, cfg.seed) == (3, 0.5, 1.0, 4)
    with pytest.raises(ConfigError, match="n_envs=5"):
        train(ToyTankEnv(station, 5), None, PPOConfig(iterations=1), tmp_path, progress=False)


def test_cli_reports_the_missing_emulator_and_trains_the_toy(tmp_path):
    exe = shutil.which("wetwell") or str(__import__("pathlib").Path(sys.executable).parent / "wetwell")
    r = subprocess.run(
        [exe, "train", "--data", str(tmp_path), "--emulator", str(tmp_path), "--out", str(tmp_path / "run")],
        capture_output=True,
        text=True,
    )
    # Before issue 5 lands: "needs wetwell.emulator.env.make_batched_env"; after: the emulator's own
    # message about the empty folder. Either way one clear line, no traceback.
    assert r.returncode == 2 and r.stderr.startswith("error:") and "Traceback" not in r.stderr, r.stderr
    r = subprocess.run(
        [
            exe,
            "train",
            "--toy",
            "--out",
            str(tmp_path / "toy"),
            "--iterations",
            "2",
            "--no-progress",
            "--set",
            "eval_every=1",
            "--set",
            "reward.c2=0.5",
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["iterations"] == 2 and summary["eval"] is not None
    assert (
        json.loads((tmp_path / "toy" / "policy" / "policy.json").read_text())["config"]["reward"]["c2"] == 0.5
    )


def test_a_tanh_policy_with_its_own_value_widths_trains_saves_and_runs(station, tmp_path):
    """The artifact records the network; the saved policy computes a tanh MLP (checked by hand)."""
    res = _run(station, tmp_path / "tanh", iterations=2, hidden=(12, 6), hidden_vf=(20, 4), activation="tanh")
    doc = json.loads((res.policy_dir / "policy.json").read_text())
    assert doc["format"] == 2 and doc["activation"] == "tanh"
    assert doc["hidden"] == [12, 6] and doc["hidden_vf"] == [20, 4]
    p = load_policy(res.policy_dir)
    assert p.meta.activation == "tanh" and p.meta.hidden_vf == (20, 4)
    x = np.random.default_rng(1).normal(6.0, 1.0, size=(5, p.meta.obs_dim))
    w = p.weights
    h = np.clip((x - p.obs_mean) / p.obs_std, -p.meta.obs_clip, p.meta.obs_clip)
    for k in range(2):
        h = np.tanh(h @ w[f"pi_w{k}"] + w[f"pi_b{k}"])
    z = h @ w["pi_out_w"] + w["pi_out_b"]
    ab = 1.0 + np.logaddexp(0.0, z)  # 1 + softplus
    a, b = ab[:, : p.meta.n_pumps], ab[:, p.meta.n_pumps :]
    np.testing.assert_allclose(p.act(x), a / (a + b), rtol=1e-6)
    with pytest.raises(ValueError, match="same depth|depth of hidden"):
        PPOConfig(hidden=(8, 8), hidden_vf=(8,))


def test_policy_formats_old_read_as_relu_unknown_refused(station, tmp_path):
    res = _run(station, tmp_path / "relu", iterations=2)
    meta = res.policy_dir / "policy.json"
    doc = json.loads(meta.read_text())
    old = {k: v for k, v in doc.items() if k not in ("activation", "hidden_vf")} | {"format": 1}
    meta.write_text(json.dumps(old))
    p = load_policy(res.policy_dir)  # format 1: ReLU, one width list for both networks
    assert p.meta.activation == "relu" and p.meta.hidden_vf is None
    meta.write_text(json.dumps(doc | {"format": 3}))
    with pytest.raises(ModelError, match="policy format 3; this wetwell reads formats 1, 2"):
        load_policy(res.policy_dir)
    meta.write_text(json.dumps(doc | {"activation": "gelu"}))
    with pytest.raises(ModelError, match="activation 'gelu'"):
        load_policy(res.policy_dir)
