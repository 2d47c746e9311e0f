"""`wetwell train`'s money flags refuse what cannot work, with the fix in the message."""

from __future__ import annotations

from typer.testing import CliRunner

from wetwell.cli import app


def _train(tmp_path, *args: str):
    return CliRunner().invoke(app, ["train", "--out", str(tmp_path / "run"), "--no-progress", *args])


def test_time_features_need_the_emulators_episodes(tmp_path):
    res = _train(tmp_path, "--toy", "--clock")
    assert res.exit_code == 2 and "--clock and --price-steps need the emulator" in res.output
    assert not (tmp_path / "run").exists()


def test_the_cost_objective_needs_a_tariff(tmp_path):
    res = _train(tmp_path, "--toy", "--objective", "cost", "--iterations", "1")
    assert res.exit_code == 2 and "has no tariff" in res.output and "docs/tariffs.md" in res.output
    assert not (tmp_path / "run" / "policy").exists()
