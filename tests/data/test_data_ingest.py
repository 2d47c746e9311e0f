"""The ingest stage end to end: real files in a temp folder, one test per kind of bad input."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wetwell.data.episodes import OUTPUT_FILES, load_episodes, load_grid, load_view
from wetwell.data.ingest import ingest
from wetwell.errors import ConfigError, DataError

MIN = 20  # shortest episode in these small files [steps]


def _run(path, station, out, **kw):
    kw.setdefault("min_steps", MIN)
    return ingest(path, station, out, **kw)


def _no_output_left(tmp_path, out):
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(f".{out.name}.")], "a temp folder was left"


# ---------------------------------------------------------------- the happy path and its contract


def test_clean_file_writes_the_contract(station, tmp_path, regular_records, write_csv):
    src = write_csv(regular_records(station, 600), tmp_path / "scada.csv")
    res = _run(src, station, tmp_path / "out")
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == sorted(OUTPUT_FILES)
    grid = load_grid(tmp_path / "out", station)
    assert list(grid.columns) == ["timestamp", *station.canonical_columns, "valid"]
    assert grid["valid"].sum() == 599  # the last record holds nothing: the last step is not covered
    ep = load_episodes(tmp_path / "out", station)
    assert list(ep.columns[:4]) == ["episode_id", "step", "timestamp", "split"]
    assert list(ep.columns[4:]) == station.canonical_columns
    summary = json.loads((tmp_path / "out" / "episodes.json").read_text())
    assert {k: summary[k] for k in ("n_episodes", "n_train", "n_test", "steps_total", "steps_min", "steps_max")} == {
        "n_episodes": 1, "n_train": 1, "n_test": 0, "steps_total": 599, "steps_min": 599, "steps_max": 599,
    }  # fmt: skip
    q = json.loads((tmp_path / "out" / "quality.json").read_text())
    assert q == res.quality and q["records_read"] == 600 and q["signals"]["level_m"]["valid"] == 600
    # With 2-min records on a 2-min grid the grid holds the records themselves.
    np.testing.assert_allclose(grid["inflow_m3h"][:599], regular_records(station, 600)["inflow_m3h"][:599])


def test_re_ingesting_gives_byte_identical_output(station, tmp_path, regular_records, write_csv):
    src = write_csv(regular_records(station, 700, dt_s=150.0), tmp_path / "scada.csv")
    _run(src, station, tmp_path / "a", split="random", seed=3)
    _run(src, station, tmp_path / "b", split="random", seed=3)
    for name in OUTPUT_FILES:
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name


def test_an_existing_output_folder_needs_force(station, tmp_path, regular_records, write_csv):
    src = write_csv(regular_records(station, 300), tmp_path / "scada.csv")
    _run(src, station, tmp_path / "out")
    with pytest.raises(DataError, match="exists and is not empty.*--force"):
        _run(src, station, tmp_path / "out")
    _run(src, station, tmp_path / "out", overwrite=True)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_a_900_s_grid_and_volume_over_the_file(tmp_path, station_with, regular_records, write_csv):
    st900 = station_with(control={"step_s": 900, "physics_substeps": 2})
    rec = regular_records(st900, 3000, dt_s=130.0)
    res = _run(write_csv(rec, tmp_path / "scada.csv"), st900, tmp_path / "out", min_steps=10)
    grid = res.grid
    assert (grid["timestamp"].diff().dropna() == pd.Timedelta(seconds=900)).all()
    # Intake volume over the valid steps equals the zero-order-hold volume of the records there.
    t = (rec["timestamp"] - rec["timestamp"][0]).dt.total_seconds().to_numpy()
    q = rec["inflow_m3h"].to_numpy()
    g0 = (grid["timestamp"] - rec["timestamp"][0]).dt.total_seconds().to_numpy()
    fine = np.arange(0, t[-1], 1.0)  # 1-s brute-force hold
    held = q[np.searchsorted(t, fine, side="right") - 1]
    for k in np.flatnonzero(grid["valid"])[:5]:
        sel = (fine >= g0[k]) & (fine < g0[k] + 900)
        assert grid["inflow_m3h"][k] * 900 == pytest.approx(held[sel].sum(), rel=1e-9)


def test_the_view_excludes_records_above_the_alarm_level(station, tmp_path, regular_records, write_csv):
    rec = regular_records(station, 600)
    rec.loc[100:129, "level_m"] = 7.5 + 0.01 * np.arange(30)  # an hour above 7.2 m
    res = _run(write_csv(rec, tmp_path / "scada.csv"), station, tmp_path / "out")
    view = load_view(tmp_path / "out")
    assert (view["timestamp"].diff().dropna() >= pd.Timedelta(seconds=240)).all()
    assert view["level_m"].max() <= station.levels.alarm_m
    assert res.quality["view"]["records_above_alarm"] == 30
    # 30 two-minute records from minute 200: held to minute 260, 4-min steps 50 … 64.
    assert res.quality["view"]["steps_excluded_above_alarm"] == 15
    assert len(view) == res.quality["view"]["steps"] - 15
    assert res.grid["level_m"].max() > station.levels.alarm_m  # the control grid keeps them


# ---------------------------------------------------------------- bad input, one kind per test


def test_semicolon_delimiter_and_decimal_comma_are_read(station, tmp_path, regular_records, write_csv):
    rec = regular_records(station, 300)
    a = _run(write_csv(rec, tmp_path / "comma.csv"), station, tmp_path / "a")
    b = _run(write_csv(rec, tmp_path / "semi.csv", sep=";", decimal=","), station, tmp_path / "b")
    assert b.quality["delimiter"] == ";"
    pd.testing.assert_frame_equal(a.grid, b.grid, rtol=1e-12)


def test_a_space_delimited_file_stops_naming_the_delimiter(station, tmp_path, regular_records, write_csv):
    src = write_csv(
        regular_records(station, 50), tmp_path / "scada.txt", sep=" ", date_format="%Y-%m-%dT%H:%M:%S"
    )
    with pytest.raises(DataError, match=r"scada.txt: found a single column .* delimited by ' '"):
        _run(src, station, tmp_path / "out")
    _no_output_left(tmp_path, tmp_path / "out")


def test_a_missing_required_column_names_it_and_the_fix(station, tmp_path, regular_records, write_csv):
    src = write_csv(regular_records(station, 50).drop(columns="inflow_m3h"), tmp_path / "scada.csv")
    with pytest.raises(DataError) as err:
        _run(src, station, tmp_path / "out")
    assert "scada.csv: required signal inflow_m3h not found" in str(err.value)
    assert "scada.columns.inflow_m3h: {column:" in str(err.value)
    _no_output_left(tmp_path, tmp_path / "out")


def test_missing_optional_columns_are_filled_and_reported(station, tmp_path, regular_records, write_csv):
    rec = regular_records(station, 300).drop(columns=["outflow_m3h", "pump3_freq_hz"])
    res = _run(write_csv(rec, tmp_path / "scada.csv"), station, tmp_path / "out")
    assert res.grid["outflow_m3h"].isna().all() and res.grid["pump3_freq_hz"].isna().all()
    assert "filled with NaN" in res.quality["notes"]["outflow_m3h"]
    assert res.summary["steps_total"] == 299  # absent optional signals do not invalidate steps


def test_a_few_text_cells_are_masked_and_counted(station, tmp_path, regular_records, write_csv):
    rec = regular_records(station, 300).astype({"level_m": object})
    rec.loc[[40, 41, 200], "level_m"] = "Comm Fail"
    res = _run(write_csv(rec, tmp_path / "scada.csv"), station, tmp_path / "out")
    assert res.quality["signals"]["level_m"]["unparsable"] == 3
    assert res.grid["valid"].sum() == 299  # three 2-min holes < 10-min tolerance: held across


def test_a_column_of_text_stops(station, tmp_path, regular_records, write_csv):
    rec = regular_records(station, 100)
    rec["inflow_m3h"] = "high"
    with pytest.raises(DataError, match=r"inflow_m3h: column 'inflow_m3h' holds text.*'high'.*lines 2-101"):
        _run(write_csv(rec, tmp_path / "scada.csv"), station, tmp_path / "out")


def test_negative_flows_are_masked_out_of_range(station, tmp_path, regular_records, write_csv):
    rec = regular_records(station, 300)
    rec.loc[100:104, "outflow_m3h"] = -20.0
    res = _run(write_csv(rec, tmp_path / "scada.csv"), station, tmp_path / "out")
    assert res.quality["signals"]["outflow_m3h"]["out_of_range"] == 5
    assert res.grid["outflow_m3h"].min() >= 0.0


def test_a_level_in_cm_stops_and_the_map_fixes_it(
    station, tmp_path, station_with, regular_records, write_csv
):
    rec = regular_records(station, 300)
    rec["level_m"] *= 100.0
    src = write_csv(rec, tmp_path / "scada.csv")
    with pytest.raises(
        DataError, match=r"level_m has 300 values above 24 m .* set scada.columns.level_m.unit: cm"
    ):
        _run(src, station, tmp_path / "out")
    cm = station_with({"columns": {"level_m": {"column": "level_m", "unit": "cm"}}})
    res = _run(src, cm, tmp_path / "out")
    assert (
        res.grid["level_m"].between(5.5, 6.5).all() or res.grid["level_m"].iloc[:-1].between(5.5, 6.5).all()
    )


def test_duplicates_and_out_of_order_rows_give_the_clean_result(
    station, tmp_path, regular_records, write_csv
):
    rec = regular_records(station, 300)
    clean = _run(write_csv(rec, tmp_path / "clean.csv"), station, tmp_path / "a")
    messy = pd.concat([rec, rec.iloc[[10, 11, 12]]]).sample(frac=1.0, random_state=1)  # exact duplicates
    conflict = rec.iloc[[50]].copy()
    conflict["inflow_m3h"] = 1.0  # same time, another value, written first: the later record wins
    messy = pd.concat([conflict, messy])
    res = _run(write_csv(messy, tmp_path / "messy.csv"), station, tmp_path / "b")
    assert res.quality["records_dropped"]["duplicate_exact"] == 3
    assert res.quality["records_dropped"]["duplicate_conflicting"] == 1
    assert res.quality["out_of_order"] > 100
    assert res.quality["records_read"] == res.quality["records_kept"] + sum(
        res.quality["records_dropped"].values()
    )
    pd.testing.assert_frame_equal(clean.grid, res.grid)


def _lisbon_local(regular_records, station, start_local, n):
    rec = regular_records(station, n)
    utc = pd.date_range(pd.Timestamp(start_local, tz="Europe/Lisbon"), periods=n, freq="120s")
    rec["timestamp"] = utc.tz_convert("Europe/Lisbon").tz_localize(None).strftime("%Y-%m-%d %H:%M:%S")
    return rec, utc


@pytest.mark.parametrize("start", ["2024-03-30 22:00", "2024-10-26 22:00"], ids=["spring", "autumn"])
def test_a_dst_jump_in_local_time_is_continuous_in_utc(
    start, tmp_path, station_with, write_csv, regular_records
):
    lisbon = station_with({"timestamp": {"column": "timestamp", "timezone": "Europe/Lisbon"}})
    rec, utc = _lisbon_local(regular_records, lisbon, start, 600)
    res = _run(write_csv(rec, tmp_path / "scada.csv"), lisbon, tmp_path / "out")
    assert res.quality["gaps"]["count"] == 0 and sum(res.quality["records_dropped"].values()) == 0
    assert res.grid["timestamp"].iloc[0] == utc[0] and res.summary["steps_total"] == 599


def test_an_unorderable_repeated_hour_is_dropped_and_counted(
    tmp_path, station_with, write_csv, regular_records
):
    lisbon = station_with({"timestamp": {"column": "timestamp", "timezone": "Europe/Lisbon"}})
    rec, _ = _lisbon_local(regular_records, lisbon, "2024-10-26 22:00", 600)
    shuffled = rec.sample(frac=1.0, random_state=0)
    res = _run(write_csv(shuffled, tmp_path / "scada.csv"), lisbon, tmp_path / "out")
    assert res.quality["records_dropped"]["dst_ambiguous"] == 60  # two passes of 01:00-01:58 local
    assert "could not be placed" in res.quality["timestamp"]["dst_ambiguous"]


def test_an_all_nan_pump_column_takes_the_pump_offline(station, tmp_path, regular_records, write_csv):
    rec = regular_records(station, 300)
    rec["pump4_power_kw"] = np.nan
    res = _run(write_csv(rec, tmp_path / "scada.csv"), station, tmp_path / "out")
    assert "taken as offline" in res.quality["notes"]["pump4_power_kw"]
    assert res.quality["signals"]["pump4_power_kw"]["missing"] == 300
    assert (res.episodes["pump4_online"] == 0).all() and (res.episodes["pump4_power_kw"] == 0).all()
    assert res.summary["steps_total"] == 299


def test_a_pump_in_maintenance_without_readings_keeps_the_steps_valid(
    station, tmp_path, regular_records, write_csv
):
    rec = regular_records(station, 300)
    rec.loc[100:199, "pump1_online"] = 0
    rec.loc[100:199, ["pump1_power_kw", "pump1_freq_hz"]] = np.nan  # the drive reports nothing
    res = _run(write_csv(rec, tmp_path / "scada.csv"), station, tmp_path / "out")
    assert res.summary["steps_total"] == 299
    off = res.grid["pump1_online"] == 0
    assert np.flatnonzero(off).tolist() == list(range(100, 200))  # records sit on the step starts
    assert (res.grid.loc[100:199, "pump1_power_kw"] == 0).all()
    assert (
        "100 records with no valid reading while the pump was offline"
        in res.quality["notes"]["pump1_power_kw"]
    )
    assert res.quality["signals"]["pump1_power_kw"]["missing"] == 100  # still counted as read


def test_an_empty_file_stops(station, tmp_path):
    (tmp_path / "scada.csv").write_bytes(b"")
    with pytest.raises(DataError, match="scada.csv: the file is empty"):
        _run(tmp_path / "scada.csv", station, tmp_path / "out")
    (tmp_path / "header.csv").write_text("timestamp,level_m\n")
    with pytest.raises(DataError, match="header.csv: a header .* but no records"):
        _run(tmp_path / "header.csv", station, tmp_path / "out")
    _no_output_left(tmp_path, tmp_path / "out")


@pytest.mark.parametrize(
    ("content", "pattern"),
    [
        (b"PK\x03\x04" + bytes(100), "Excel workbook"),
        (bytes(range(256)) * 4, "binary content"),
        (b"PAR1garbage", "not a readable Parquet table"),
    ],
    ids=["xlsx", "binary", "broken-parquet"],
)
def test_a_file_that_is_not_a_table_stops(station, tmp_path, content, pattern):
    (tmp_path / "scada.dat").write_bytes(content)
    with pytest.raises(DataError, match=pattern):
        _run(tmp_path / "scada.dat", station, tmp_path / "out")
    _no_output_left(tmp_path, tmp_path / "out")


def test_timestamps_that_do_not_parse_name_the_lines_and_the_fix(
    station, tmp_path, regular_records, write_csv
):
    rec = regular_records(station, 50).astype({"timestamp": str})
    rec.loc[[7, 8], "timestamp"] = "31/02/2024 10:00"
    with pytest.raises(
        DataError, match=r"2 timestamps .* '31/02/2024 10:00'.* lines 9-10.*scada.timestamp.format"
    ):
        _run(write_csv(rec, tmp_path / "scada.csv"), station, tmp_path / "out")


def test_no_timestamp_column_stops(station, tmp_path, regular_records, write_csv):
    src = write_csv(
        regular_records(station, 50).rename(columns={"timestamp": "Data/Hora"}), tmp_path / "scada.csv"
    )
    with pytest.raises(
        DataError, match=r"no timestamp column 'timestamp'.*Data/Hora.*scada.timestamp.column"
    ):
        _run(src, station, tmp_path / "out")


def test_a_utility_export_with_its_own_names_and_units(tmp_path, station_with, regular_records, write_csv):
    """l/s, cm, W, on/off words and booleans, local day-first timestamps with an offset."""
    utility = station_with(
        {
            "timestamp": {"column": "DataHora", "timezone": "Europe/Lisbon", "format": "%d/%m/%Y %H:%M:%S%z"},
            "columns": {
                "inflow_m3h": {"column": "Caudal Entrada", "unit": "l/s"},
                "level_m": {"column": "Nivel", "unit": "cm"},
                "pump1_power_kw": {"column": "B1 Potencia", "unit": "W"},
                "pump1_online": {"column": "B1 Disponivel"},
                "pump2_online": {"column": "B2 Disponivel"},
            },
        }
    )
    rec = regular_records(utility, 300)
    export = rec.rename(
        columns={"inflow_m3h": "Caudal Entrada", "level_m": "Nivel", "pump1_power_kw": "B1 Potencia"}
    )
    export["DataHora"] = rec["timestamp"].dt.tz_convert("Europe/Lisbon").dt.strftime("%d/%m/%Y %H:%M:%S%z")
    export = export.drop(columns="timestamp")
    export["Caudal Entrada"] /= 3.6
    export["Nivel"] *= 100.0
    export["B1 Potencia"] *= 1000.0
    export["B1 Disponivel"] = np.where(np.arange(300) < 150, "ON", "off")
    export["B2 Disponivel"] = np.arange(300) % 2 == 0
    export = export.drop(columns=["pump1_online", "pump2_online"])
    res = _run(write_csv(export, tmp_path / "export.csv"), utility, tmp_path / "out")
    grid = res.grid[res.grid["valid"]]
    np.testing.assert_allclose(grid["inflow_m3h"], rec["inflow_m3h"][: len(grid)], rtol=1e-12)
    np.testing.assert_allclose(grid["level_m"], rec["level_m"][: len(grid)], rtol=1e-12)
    np.testing.assert_allclose(grid["pump1_power_kw"], rec["pump1_power_kw"][: len(grid)], rtol=1e-12)
    assert grid["pump1_online"].tolist() == [1] * 150 + [0] * (len(grid) - 150)
    assert grid["pump2_online"].tolist() == [1, 0] * (len(grid) // 2) + [1] * (len(grid) % 2)
    assert res.quality["signals"]["inflow_m3h"]["source_column"] == "Caudal Entrada"


def test_an_unknown_unit_or_signal_in_the_map_is_a_config_error(
    station, tmp_path, station_with, regular_records, write_csv
):
    src = write_csv(regular_records(station, 50), tmp_path / "scada.csv")
    with pytest.raises(ConfigError, match=r"scada.columns.inflow_m3h.unit = 'gal/min'.*accepted"):
        _run(
            src,
            station_with({"columns": {"inflow_m3h": {"column": "inflow_m3h", "unit": "gal/min"}}}),
            tmp_path / "o",
        )
    with pytest.raises(ConfigError, match="pump9_power_kw not signals of station"):
        _run(src, station_with({"columns": {"pump9_power_kw": {"column": "x"}}}), tmp_path / "o")


def test_a_file_without_a_long_enough_stretch_says_why(station, tmp_path, regular_records, write_csv):
    src = write_csv(regular_records(station, 100), tmp_path / "scada.csv")
    with pytest.raises(DataError, match=r"no stretch of 200 valid 120-s steps \(longest: 99\)"):
        ingest(src, station, tmp_path / "out")
    _no_output_left(tmp_path, tmp_path / "out")


@settings(max_examples=12, deadline=None)
@given(
    order_seed=st.integers(0, 2**31 - 1),
    n_dups=st.integers(0, 20),
    dt_s=st.sampled_from([60.0, 120.0, 150.0, 200.0]),
)
def test_row_order_and_exact_duplicates_never_change_the_output(
    station, regular_records, write_csv, order_seed, n_dups, dt_s
):
    """Property: the output depends on the records, not on their order or repetition;
    and ingesting one file twice gives byte-identical files."""
    rec = regular_records(station, 400, dt_s=dt_s, seed=order_seed % 1000)
    rng = np.random.default_rng(order_seed)
    messy = pd.concat([rec, rec.iloc[rng.integers(0, len(rec), n_dups)]])
    messy = messy.iloc[rng.permutation(len(messy))]
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        clean = _run(write_csv(rec, root / "clean.csv"), station, root / "a")
        src = write_csv(messy, root / "messy.csv")
        first = _run(src, station, root / "b", split="random", seed=1)
        _run(src, station, root / "c", split="random", seed=1)
        for name in OUTPUT_FILES:
            assert (root / "b" / name).read_bytes() == (root / "c" / name).read_bytes(), name
        # The frames are read from the folders written (IngestResult reads them when asked).
        pd.testing.assert_frame_equal(clean.grid, first.grid)
        pd.testing.assert_frame_equal(clean.view, first.view)
    assert first.quality["records_dropped"]["duplicate_exact"] == len(messy) - len(rec)
