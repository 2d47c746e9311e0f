"""Real exports in: one test per kind of export and flaw (docs/ingest.md, "Kinds tried").

Each fixture file is written here, from the tunnel station's virtual history or a small
regular record; each test runs the ``wetwell ingest`` command and asserts its exit code, the
message's key words, the counts in ``quality.json``, and that a failure leaves nothing in
``--out``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import typer
import yaml
from typer.testing import CliRunner

from wetwell.config import default_station_path, load_station
from wetwell.data.commands import register
from wetwell.data.episodes import MARKER_FILE
from wetwell.station.export import FLOW_ZERO_OFFSET_M3H, export_frame, write_export
from wetwell.station.simulate import simulate_history

TUNNEL = default_station_path().parent / "tunnel.yaml"


def _app() -> typer.Typer:
    app = typer.Typer()

    @app.callback()
    def _root() -> None:
        pass

    register(app)
    return app


def _ingest(src: Path, station: Path, out: Path, *extra: str) -> tuple[int, str, dict[str, Any] | None]:
    result = CliRunner().invoke(
        _app(),
        ["ingest", str(src), "--station", str(station), "--out", str(out), "--min-steps", "20", *extra],
    )
    assert "Traceback" not in result.output
    quality = json.loads((out / "quality.json").read_text()) if (out / "quality.json").is_file() else None
    return result.exit_code, " ".join(result.output.split()), quality


def _nothing_left(out: Path) -> bool:
    siblings = list(out.parent.glob(f".{out.name}.*"))
    return not out.exists() and not siblings


@pytest.fixture(scope="module")
def tunnel() -> Any:
    return load_station(TUNNEL)


@pytest.fixture(scope="module")
def tunnel_history(tunnel: Any) -> pd.DataFrame:
    return simulate_history(tunnel, 3.0, seed=0).history


def _station_file(tmp_path: Path, base: Path, **scada: Any) -> Path:
    data = yaml.safe_load(base.read_text())
    data["scada"] = {**data["scada"], **scada}
    path = tmp_path / "station.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _canonical_csv_station(tmp_path: Path, **scada: Any) -> Path:
    """The default station reading canonical column names."""
    return _station_file(tmp_path, default_station_path(), **scada)


def _records(n: int = 200, dt_s: float = 120.0, seed: int = 0) -> pd.DataFrame:
    st = load_station(default_station_path())
    rng = np.random.default_rng(seed)
    t = pd.Timestamp("2024-01-08T00:00:00Z") + pd.to_timedelta(np.arange(n) * dt_s, unit="s")
    data: dict[str, Any] = {
        "timestamp": t.strftime("%Y-%m-%dT%H:%M:%SZ"),
        "level_m": 6.0 + 0.2 * np.sin(np.arange(n) / 30.0) + 0.01 * rng.standard_normal(n),
        "inflow_m3h": 7000.0 + 300.0 * rng.standard_normal(n),
        "outflow_m3h": 7000.0 + 300.0 * rng.standard_normal(n),
    }
    for i in range(st.n_pumps):
        power, freq, online = st.pump_columns(i)
        on = i < 2
        data[power] = np.where(on, 80.0 + rng.standard_normal(n), 0.0)
        data[freq] = np.where(on, 45.0 + 0.1 * rng.standard_normal(n), 0.0)
        data[online] = 1
    return pd.DataFrame(data)


# ---------------------------------------------------------------- the tunnel station's export


def test_tunnel_xlsx_with_units_row_and_volumes_per_15_min(tmp_path, tunnel, tunnel_history):
    src = write_export(tunnel_history, tunnel, tmp_path / "tunnel.xlsx")
    code, text, q = _ingest(src, TUNNEL, tmp_path / "out")
    assert code == 0, text
    assert q is not None and q["format"] == "xlsx" and q["sheet"] == "Historico"
    assert q["header_rows"]["count"] == 1 and q["header_rows"]["how"] == "declared"
    assert q["header_rows"]["rows"][0][2] == "m3/15 min"
    assert q["signals"]["inflow_m3h"]["unit"] == "m3/15 min"
    # m3 per 15 min x 4 = m3/h: the recorded mean comes back within the export's rounding.
    grid = pd.read_parquet(tmp_path / "out" / "grid.parquet")
    truth = tunnel_history["inflow_m3h"].mean()
    assert grid["inflow_m3h"].mean() == pytest.approx(truth, rel=0.01)
    # A stopped drive reads -0.02 Hz: clipped to 0 and counted, never masked.
    freq = q["signals"]["pump1_freq_hz"]
    assert freq["zero_offsets"] > 0 and freq["out_of_range"] == 0
    # P8 is marked out of service: offline throughout, said in the notes.
    assert "available: false" in q["notes"]["pump8_power_kw"]
    assert (grid["pump8_online"] == 0).all()
    assert any(f["pump"] == "P8" and f["whole_export"] for f in q["pumps_out_of_service"])
    assert q["grid"]["step_s"] == 900 and q["view"]["step_s"] == 900


def test_export_writes_a_zero_offset_when_every_pump_is_off(tunnel):
    n = 4
    history = pd.DataFrame(
        {
            "timestamp": pd.date_range("2024-01-01", periods=n, freq="15min", tz="UTC"),
            **{c: np.zeros(n) for c in tunnel.canonical_columns},
        }
    )
    frame, units = export_frame(history, tunnel)
    assert (frame["Caudal Elevado"] == FLOW_ZERO_OFFSET_M3H).all()
    assert units[1:3] == ["m", "m3/15 min"]


def test_unknown_sheet_is_refused_naming_the_sheets(tmp_path, tunnel, tunnel_history):
    src = write_export(tunnel_history, tunnel, tmp_path / "tunnel.xlsx")
    station = _station_file(tmp_path, TUNNEL, sheet="Dados")
    code, text, _ = _ingest(src, station, tmp_path / "out")
    assert code == 2 and "scada.sheet" in text and "'Historico'" in text
    assert _nothing_left(tmp_path / "out")


def test_units_row_that_disagrees_with_the_map_is_refused(tmp_path, tunnel, tunnel_history):
    src = write_export(tunnel_history, tunnel, tmp_path / "tunnel.xlsx")
    data = yaml.safe_load(TUNNEL.read_text())
    data["scada"]["columns"]["inflow_m3h"]["unit"] = "m3/h"
    station = tmp_path / "wrong.yaml"
    station.write_text(yaml.safe_dump(data, sort_keys=False))
    code, text, _ = _ingest(src, station, tmp_path / "out")
    assert code == 2 and "units row" in text and "m3/15 min" in text and "inflow_m3h" in text
    assert _nothing_left(tmp_path / "out")


def _write_xls(history: pd.DataFrame, station: Any, path: Path) -> Path:
    """The utility's export as an Excel 97-2003 workbook: date cells, a units row, the sheet."""
    import xlwt

    frame, units = export_frame(history, station)
    book = xlwt.Workbook()
    sheet = book.add_sheet(str(station.scada.sheet))
    when = xlwt.easyxf(num_format_str="DD/MM/YYYY HH:MM")
    for c, (name, unit) in enumerate(zip(frame.columns, units, strict=True)):
        sheet.write(0, c, str(name))
        sheet.write(1, c, unit)
    for r, row in enumerate(frame.itertuples(index=False), start=2):
        sheet.write(r, 0, row[0].to_pydatetime(), when)
        for c, v in enumerate(row[1:], start=1):
            sheet.write(r, c, float(v))
    book.save(str(path))
    return path


def test_old_xls_workbook_reads_as_its_xlsx(tmp_path, tunnel, tunnel_history):
    """An Excel 97-2003 export (written by xlwt) gives the grid its .xlsx twin gives."""
    xls = _write_xls(tunnel_history, tunnel, tmp_path / "tunnel.xls")
    assert xls.read_bytes()[:8] == b"\xd0\xcf\x11\xe0\xa1\xb1\x1a\xe1"  # an OLE2 file, not a zip
    code, text, q = _ingest(xls, TUNNEL, tmp_path / "a")
    assert code == 0, text
    assert q is not None and q["format"] == "xls" and q["sheet"] == "Historico"
    assert q["header_rows"]["count"] == 1 and q["header_rows"]["rows"][0][2] == "m3/15 min"
    assert q["records_read"] == len(tunnel_history)
    xlsx = write_export(tunnel_history, tunnel, tmp_path / "tunnel.xlsx")
    code, text, _ = _ingest(xlsx, TUNNEL, tmp_path / "b")
    assert code == 0, text
    grid = pd.read_parquet(tmp_path / "a" / "grid.parquet")
    pd.testing.assert_frame_equal(grid, pd.read_parquet(tmp_path / "b" / "grid.parquet"))
    assert grid["inflow_m3h"].mean() == pytest.approx(tunnel_history["inflow_m3h"].mean(), rel=0.01)


def test_damaged_xls_workbook_is_refused_with_the_fix(tmp_path):
    src = tmp_path / "old.xls"
    src.write_bytes(b"\xd0\xcf\x11\xe0\xa1\xb1\x1a\xe1" + b"\x00" * 600)
    code, text, _ = _ingest(src, default_station_path(), tmp_path / "out")
    assert code == 2 and "old.xls" in text and "not a readable Excel workbook" in text
    assert "save it again as .xlsx or CSV" in text
    assert _nothing_left(tmp_path / "out")


# ---------------------------------------------------------------- CSV dialects


def _decimal_comma(frame: pd.DataFrame) -> pd.DataFrame:
    out = frame.copy()
    for c in out.columns[1:]:
        if out[c].dtype.kind == "f":
            out[c] = out[c].map(lambda v: f"{v:.2f}".replace(".", ","))
    return out


@pytest.mark.parametrize(
    ("encoding", "newline", "sep"),
    [("utf-8-sig", "\r\n", ";"), ("utf-16", "\r\n", "\t"), ("latin-1", "\n", ";")],
)
def test_csv_dialects_decimal_comma_bom_crlf_utf16(tmp_path, encoding, newline, sep):
    rec = _decimal_comma(_records())
    src = tmp_path / "scada.csv"
    rec.to_csv(src, sep=sep, index=False, encoding=encoding, lineterminator=newline)
    code, text, q = _ingest(src, default_station_path(), tmp_path / "out")
    assert code == 0, text
    assert q is not None and q["delimiter"] == sep and q["records_kept"] == 200
    grid = pd.read_parquet(tmp_path / "out" / "grid.parquet")
    assert grid["inflow_m3h"].mean() == pytest.approx(7000.0, rel=0.02)
    assert q["signals"]["inflow_m3h"]["unparsable"] == 0


def test_units_row_is_detected_and_reported(tmp_path):
    rec = _decimal_comma(_records())
    units = pd.DataFrame([["", "m", "m3/h", "m3/h"] + ["kW", "Hz", "0/1"] * 5], columns=rec.columns)
    src = tmp_path / "scada.csv"
    pd.concat([units, rec]).to_csv(src, sep=";", index=False)
    code, text, q = _ingest(src, default_station_path(), tmp_path / "out")
    assert code == 0, text
    assert q is not None and q["header_rows"] == {
        "count": 1,
        "how": "detected",
        "rows": [["nan", "m", "m3/h", "m3/h"] + ["kW", "Hz", "0/1"] * 5],
    }
    assert q["records_read"] == 200


def test_declared_header_rows_that_hold_records_are_refused(tmp_path):
    src = tmp_path / "scada.csv"
    _records().to_csv(src, index=False)
    station = _canonical_csv_station(tmp_path, header_rows=2)
    code, text, _ = _ingest(src, station, tmp_path / "out")
    assert code == 2 and "header_rows = 2" in text and "holds a record" in text
    assert _nothing_left(tmp_path / "out")


def test_thousands_separators_are_read_in_both_locales(tmp_path):
    rec = _records()
    # ';' file with a decimal comma: 7.012,35 means 7012.35.
    local = rec.copy()
    local["inflow_m3h"] = rec["inflow_m3h"].map(
        lambda v: f"{v:,.2f}".replace(",", " ").replace(".", ",").replace(" ", ".")
    )
    local["level_m"] = rec["level_m"].map(lambda v: f"{v:.2f}".replace(".", ","))
    (tmp_path / "a").mkdir()
    src = tmp_path / "a" / "semicolon.csv"
    local.to_csv(src, sep=";", index=False)
    code, text, q = _ingest(src, default_station_path(), tmp_path / "a" / "out")
    assert code == 0, text
    grid = pd.read_parquet(tmp_path / "a" / "out" / "grid.parquet")
    assert grid["inflow_m3h"].mean() == pytest.approx(7000.0, rel=0.02)
    assert q is not None
    # ',' file: a quoted "7,012" is seven thousand and twelve.
    comma = rec.copy()
    comma["inflow_m3h"] = rec["inflow_m3h"].round().map(lambda v: f"{v:,.0f}")
    (tmp_path / "b").mkdir()
    src = tmp_path / "b" / "comma.csv"
    comma.to_csv(src, index=False)
    code, text, _ = _ingest(src, default_station_path(), tmp_path / "b" / "out")
    assert code == 0, text
    grid = pd.read_parquet(tmp_path / "b" / "out" / "grid.parquet")
    assert grid["inflow_m3h"].mean() == pytest.approx(7000.0, rel=0.02)


def test_ambiguous_thousands_column_is_refused_naming_it(tmp_path):
    rec = _records()
    # Every inflow value is d.ddd and nothing in the ';' file says which mark is decimal.
    for c in rec.columns[1:]:
        rec[c] = rec[c].map(lambda v: f"{v:.0f}")
    rec["inflow_m3h"] = rec["inflow_m3h"].map(lambda v: f"{int(v) // 1000}.{int(v) % 1000:03d}")
    src = tmp_path / "scada.csv"
    rec.to_csv(src, sep=";", index=False)
    code, text, _ = _ingest(src, default_station_path(), tmp_path / "out")
    assert code == 2 and "'inflow_m3h' is ambiguous" in text and "thousands separator" in text
    assert _nothing_left(tmp_path / "out")


# ---------------------------------------------------------------- units and values


def test_volume_per_record_is_divided_by_each_records_interval(tmp_path):
    rng = np.random.default_rng(3)
    rec = _records(300)
    dt_s = rng.choice([120.0, 180.0, 300.0], size=300)
    t = pd.Timestamp("2024-01-08T00:00:00Z") + pd.to_timedelta(
        np.concatenate([[0.0], np.cumsum(dt_s[:-1])]), unit="s"
    )
    rec["timestamp"] = t.strftime("%Y-%m-%dT%H:%M:%SZ")
    flow = rec["inflow_m3h"].to_numpy()
    rec["inflow_m3h"] = flow * dt_s / 3600.0 * 1000.0  # litres in the interval to the next record
    src = tmp_path / "scada.csv"
    rec.to_csv(src, index=False)
    station = _canonical_csv_station(
        tmp_path, columns={"inflow_m3h": {"column": "inflow_m3h", "unit": "l per interval"}}
    )
    code, text, q = _ingest(src, station, tmp_path / "out")
    assert code == 0, text
    assert q is not None and "inflow_m3h_volume" in q["notes"]
    grid = pd.read_parquet(tmp_path / "out" / "grid.parquet")
    volume_m3 = float((grid["inflow_m3h"] * 120.0 / 3600.0).sum())
    truth_m3 = float((flow[:-1] * dt_s[:-1] / 3600.0).sum())
    assert volume_m3 == pytest.approx(truth_m3, rel=0.01)


@pytest.mark.parametrize("cell", ["inf", "-inf", "1e309", "-1e309"])
def test_infinite_values_are_counted_out_of_range(tmp_path, cell):
    rec = _records().astype({"level_m": object, "inflow_m3h": object})
    rec.loc[[50, 51, 120], "inflow_m3h"] = cell
    rec.loc[60, "level_m"] = cell
    src = tmp_path / "scada.csv"
    rec.to_csv(src, index=False)
    code, text, q = _ingest(src, default_station_path(), tmp_path / "out")
    assert code == 0, text
    assert q is not None
    assert q["signals"]["inflow_m3h"]["out_of_range"] == 3
    assert q["signals"]["level_m"]["out_of_range"] == 1


def test_zero_offsets_are_clipped_and_counted(tmp_path):
    rec = _records()
    rec.loc[:49, "outflow_m3h"] = -0.03
    rec.loc[:, "pump3_freq_hz"] = -0.02
    rec.loc[100:104, "outflow_m3h"] = -500.0  # a real negative reading: out of range
    src = tmp_path / "scada.csv"
    rec.to_csv(src, index=False)
    code, text, q = _ingest(src, default_station_path(), tmp_path / "out")
    assert code == 0, text
    assert q is not None
    out = q["signals"]["outflow_m3h"]
    assert (out["zero_offsets"], out["out_of_range"]) == (50, 5)
    assert q["signals"]["pump3_freq_hz"]["zero_offsets"] == 200
    assert q["signals"]["pump3_freq_hz"]["valid"] == 200


def test_idle_pump_is_reported_with_the_fix(tmp_path):
    rec = _records()
    src = tmp_path / "scada.csv"
    rec.to_csv(src, index=False)
    code, text, q = _ingest(src, default_station_path(), tmp_path / "out")
    assert code == 0, text
    assert q is not None
    idle = {f["pump"] for f in q["pumps_out_of_service"] if f["whole_export"]}
    assert idle == {"P3", "P4", "P5"}
    assert "available: false" in q["notes"]["P3_idle"]


def test_partial_export_timestamps_and_inflow_only(tmp_path):
    rec = _records(400)[["timestamp", "inflow_m3h"]]
    src = tmp_path / "scada.csv"
    rec.to_csv(src, index=False)
    out = tmp_path / "out"
    code, text, q = _ingest(src, default_station_path(), out)
    assert code == 0, text
    assert q is not None and q["validity_signals"] == ["inflow_m3h"]
    assert "partial export" in q["notes"]["level_m"]
    from wetwell.data.episodes import load_view
    from wetwell.errors import DataError

    with pytest.raises(DataError, match=r"emulator needs level_m, outflow_m3h.*no value for level_m"):
        load_view(out)


def test_control_characters_are_escaped_in_messages(tmp_path):
    rec = _records().rename(columns={"inflow_m3h": "inflow\x1b[2J"})
    src = tmp_path / "scada.csv"
    rec.to_csv(src, index=False)
    code, text, _ = _ingest(src, default_station_path(), tmp_path / "out")
    assert code == 2 and "\x1b" not in text and "inflow\\x1b[2J" in text
    assert _nothing_left(tmp_path / "out")


def test_hourly_station_needs_no_extra_fields(tmp_path):
    data = yaml.safe_load(default_station_path().read_text())
    data["control"] = {"step_s": 3600}
    del data["scada"]["gap_tolerance_s"]  # derived from the step when not given
    path = tmp_path / "hourly.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    st = load_station(path)
    assert st.control.physics_substeps == 60 and st.scada.gap_tolerance_s == 9000
    rec = _records(24 * 12, dt_s=300.0)
    src = tmp_path / "scada.csv"
    rec.to_csv(src, index=False)
    code, text, q = _ingest(src, path, tmp_path / "out")
    assert code == 0, text
    assert q is not None and q["grid"]["step_s"] == 3600 and q["view"]["step_s"] == 3600


# ---------------------------------------------------------------- the user's files


def test_force_replaces_only_an_earlier_ingest_output(tmp_path):
    src = tmp_path / "scada.csv"
    _records().to_csv(src, index=False)
    station = default_station_path()
    out = tmp_path / "out"
    assert _ingest(src, station, out)[0] == 0 and (out / MARKER_FILE).is_file()
    code, text, _ = _ingest(src, station, out, "--force")
    assert code == 0, text
    # A folder of the user's: refused even with --force, left as it was.
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    code, text, _ = _ingest(src, station, mine, "--force")
    assert code == 2 and MARKER_FILE in text and (mine / "notes.txt").read_text() == "keep me"
    # A file, the current folder, a folder holding the input: refused.
    code, text, _ = _ingest(src, station, src, "--force")
    assert code == 2 and "is a file" in text and src.is_file()
    code, text, _ = _ingest(src, station, tmp_path, "--force")
    assert code == 2 and "holds" in text and src.is_file()
    cwd = os.getcwd()
    try:
        os.chdir(out)
        code, text, _ = _ingest(src, station, Path("."), "--force")
    finally:
        os.chdir(cwd)
    assert code == 2 and "current folder" in text


def test_stale_temporary_folder_of_an_interrupted_ingest_is_removed(tmp_path):
    stale = tmp_path / ".out.abc123.tmp"
    stale.mkdir()
    (stale / "grid.parquet").write_bytes(b"PAR1")
    src = tmp_path / "scada.csv"
    _records().to_csv(src, index=False)
    code, text, _ = _ingest(src, default_station_path(), tmp_path / "out")
    assert code == 0, text
    assert not stale.exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_sigterm_while_writing_removes_the_temporary_folder(tmp_path, monkeypatch):
    import signal

    from wetwell.data import ingest as ingest_module

    def _killed(*_args: Any, **_kw: Any) -> None:
        os.kill(os.getpid(), signal.SIGTERM)

    monkeypatch.setattr(ingest_module, "write_table", _killed)
    src = tmp_path / "scada.csv"
    _records().to_csv(src, index=False)
    st = load_station(default_station_path())
    with pytest.raises(SystemExit):
        ingest_module.ingest(src, st, tmp_path / "out", min_steps=20)
    assert _nothing_left(tmp_path / "out")


# ---------------------------------------------------------------- mass balance


def _no_units_row_station(tmp_path: Path, name: str, **scada: Any) -> Path:
    data = yaml.safe_load(TUNNEL.read_text())
    data["scada"]["header_rows"] = 0
    data["scada"].update(scada)
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def test_mass_balance_agrees_on_the_tunnel_export(tmp_path, tunnel, tunnel_history):
    src = write_export(tunnel_history, tunnel, tmp_path / "tunnel.xlsx")
    code, text, q = _ingest(src, TUNNEL, tmp_path / "out")
    assert code == 0, text
    assert q is not None and q["mass_balance"]["checked"]
    assert q["mass_balance"]["inflow_vs_outflow"] == pytest.approx(1.0, abs=0.02)
    assert q["mass_balance"]["storage_vs_net"] == pytest.approx(1.0, abs=0.1)
    assert "factor" not in q["mass_balance"]


def test_mass_balance_factor_is_refused_unless_confirmed(tmp_path, tunnel, tunnel_history):
    plain = load_station(_no_units_row_station(tmp_path, "plain.yaml"))
    src = write_export(tunnel_history, plain, tmp_path / "tunnel.xlsx")
    data = yaml.safe_load((tmp_path / "plain.yaml").read_text())
    data["scada"]["columns"]["outflow_m3h"]["unit"] = "l/s"  # the export is in m3/h
    wrong = tmp_path / "wrong.yaml"
    wrong.write_text(yaml.safe_dump(data, sort_keys=False))
    code, text, _ = _ingest(src, wrong, tmp_path / "out")
    assert code == 2 and "mass balance" in text and "factor of 0.2778" in text
    assert "different units" in text and "scada.mass_balance_confirmed: 0.2778" in text
    assert _nothing_left(tmp_path / "out")
    data["scada"]["mass_balance_confirmed"] = 0.2778
    wrong.write_text(yaml.safe_dump(data, sort_keys=False))
    code, text, q = _ingest(src, wrong, tmp_path / "out")
    assert code == 0, text
    assert (
        q is not None
        and q["mass_balance"]["confirmed"]
        and q["mass_balance"]["factor"] == pytest.approx(1 / 3.6)
    )


def test_split_warns_when_the_test_share_is_far_and_flows_only_in_test(tmp_path):
    rec = _records(600)
    rec = rec.drop(index=range(380, 400)).reset_index(drop=True)  # a gap: two episodes
    rec.loc[400:, "inflow_m3h"] += 9000.0  # the storm is in the last episode only
    # a real meter's noise: a flat 90.000 kW for 400 min is a frozen reading (data/stuck.py)
    rec.loc[400:, "pump3_power_kw"] = 90.0 + np.random.default_rng(1).standard_normal(len(rec) - 400)
    src = tmp_path / "scada.csv"
    rec.to_csv(src, index=False)
    code, text, q = _ingest(src, default_station_path(), tmp_path / "out")
    assert code == 0, text
    assert q is not None
    warnings = " ".join(q["split_warnings"])
    assert "far from --test-frac 20%" in warnings
    assert "pump P3 runs only in the test episodes" in warnings
    assert "scores on the highest flows are extrapolation" in warnings
    assert "split:" in text
