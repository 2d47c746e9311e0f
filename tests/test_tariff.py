"""The tariff: time-of-use in local time across DST, price series at any step, the day-ahead rule."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from wetwell.config import Tariff, load_station
from wetwell.errors import ConfigError, DataError
from wetwell.tariff import (
    PriceBook,
    day_ahead_prices,
    demand_charge,
    known_until,
    price_at,
    prices_ahead,
    step_prices,
    write_price_series,
)

LISBON_TOU = {
    "timezone": "Europe/Lisbon",
    "holidays": ["2024-04-25"],
    "time_of_use": {
        "default_per_kwh": 0.10,
        "periods": [
            {"days": ["mon", "tue", "wed", "thu", "fri"], "from_h": 8, "to_h": 22, "price_per_kwh": 0.20},
        ],
    },
}


def _hours(day_local: str, tz: str) -> pd.DatetimeIndex:
    """Every UTC hour that starts within one local day (23, 24 or 25 of them)."""
    a = pd.Timestamp(day_local).tz_localize(tz).tz_convert("UTC")
    b = (pd.Timestamp(day_local) + pd.Timedelta(days=1)).tz_localize(tz).tz_convert("UTC")
    return pd.date_range(a, b, freq="1h", inclusive="left")


def test_peak_follows_local_time_across_both_dst_changes():
    tariff = Tariff.model_validate(LISBON_TOU)
    # Lisbon: UTC+0 in winter, UTC+1 in summer; DST starts 2024-03-31, ends 2024-10-27 (Sundays).
    for day, utc_start in (("2024-03-29", 8), ("2024-04-01", 7), ("2024-10-25", 7), ("2024-10-28", 8)):
        hours = _hours(day, "Europe/Lisbon")
        peak = price_at(tariff, hours) == 0.20
        assert peak.sum() == 14, day
        assert hours[peak][0].hour == utc_start, day  # 08:00 local in UTC
    # The change days are Sundays (off-peak all day) with 23 and 25 hours.
    for day, n in (("2024-03-31", 23), ("2024-10-27", 25)):
        hours = _hours(day, "Europe/Lisbon")
        assert len(hours) == n and (price_at(tariff, hours) == 0.10).all()
    # A Monday after the spring change: 14 peak hours, the first at 07:00 UTC.
    monday = _hours("2024-04-01", "Europe/Lisbon")
    assert (price_at(tariff, monday) == 0.20).sum() == 14


def test_holidays_weekdays_and_seasons():
    tariff = Tariff.model_validate(
        {
            **LISBON_TOU,
            "time_of_use": {
                "default_per_kwh": 0.10,
                "periods": [
                    {"days": ["holiday"], "price_per_kwh": 0.05},
                    {"months": [12, 1, 2], "from_h": 18, "to_h": 21, "price_per_kwh": 0.40},
                    {
                        "days": ["mon", "tue", "wed", "thu", "fri"],
                        "from_h": 8,
                        "to_h": 22,
                        "price_per_kwh": 0.20,
                    },
                    {"from_h": 23, "to_h": 2, "price_per_kwh": 0.07},  # wraps midnight
                ],
            },
        }
    )
    at = lambda s: float(price_at(tariff, [pd.Timestamp(s).tz_localize("Europe/Lisbon")])[0])  # noqa: E731
    assert at("2024-04-25 12:00") == 0.05  # a Thursday holiday: the holiday period, not the weekday one
    assert at("2024-04-24 12:00") == 0.20
    assert at("2024-01-10 19:00") == 0.40  # winter evening beats the weekday band (listed first)
    assert at("2024-07-10 19:00") == 0.20
    assert at("2024-04-27 12:00") == 0.10  # Saturday
    assert at("2024-04-27 23:30") == 0.07 and at("2024-04-28 01:30") == 0.07
    assert at("2024-04-28 02:00") == 0.10


def test_step_price_is_the_time_mean_over_the_step(tmp_path):
    # Hourly prices 10, 20, 30, 40 EUR/MWh priced on a 2-h step and on a 15-min step.
    times = pd.date_range("2024-01-01", periods=4, freq="1h", tz="UTC")
    path = write_price_series(pd.DataFrame({"timestamp": times, "p": [10.0, 20, 30, 40]}), tmp_path / "p.csv")
    tariff = Tariff.model_validate({"series": {"file": str(path), "column": "p", "unit": "per_mwh"}})
    two_h = step_prices(tariff, times[::2], 7200)
    assert np.allclose(two_h, [0.015, 0.035])
    quarter = step_prices(tariff, pd.date_range(times[0], periods=16, freq="15min"), 900)
    assert np.allclose(quarter, np.repeat([0.01, 0.02, 0.03, 0.04], 4))
    with pytest.raises(DataError, match="no price for 2024-01-01 04:00"):
        step_prices(tariff, [times[-1] + pd.Timedelta(hours=1)], 900)


def test_bad_price_files_are_refused_with_file_and_rows(tmp_path):
    path = tmp_path / "p.csv"
    path.write_text("timestamp,p\n2024-01-01T00:00Z,10\n2024-01-01T01:00Z,\n")
    tariff = Tariff.model_validate({"series": {"file": str(path), "column": "p"}})
    with pytest.raises(DataError, match=r"p.csv: column 'p' has 1 missing.*rows \[3\]"):
        PriceBook.of(tariff)
    with pytest.raises(DataError, match="no column 'price'"):
        PriceBook.of(Tariff.model_validate({"series": {"file": str(path)}}))
    with pytest.raises(DataError, match="price file not found"):
        PriceBook.of(Tariff.model_validate({"series": {"file": str(tmp_path / "none.csv")}}))


def test_tariff_schema_errors_name_the_field(tmp_path):
    from wetwell.config import station_from_dict

    base = load_station("stations/default.yaml").model_dump()
    for tariff, expect in (
        ({}, "either time_of_use"),
        ({**LISBON_TOU, "timezone": "Mars/Olympus"}, "not an IANA zone"),
        (
            {
                "time_of_use": {
                    "default_per_kwh": 0.1,
                    "periods": [{"from_h": 5, "to_h": 5, "price_per_kwh": 1}],
                }
            },
            "empty",
        ),
    ):
        with pytest.raises(ConfigError, match=expect) as err:
            station_from_dict({**base, "tariff": tariff}, "t.yaml")
        assert "tariff" in str(err.value)


def test_day_ahead_rule_publishes_tomorrow_at_13_local_across_dst():
    tariff = Tariff.model_validate(
        {"series": {"file": "x.csv"}, "timezone": "Europe/Brussels", "publish_h": 13}
    )
    assert tariff.rule == "day_ahead"
    # 2024-10-26 (Saturday, CEST = UTC+2), the day before the autumn change.
    before = known_until(tariff, pd.Timestamp("2024-10-26 10:59", tz="UTC"))  # 12:59 local
    after = known_until(tariff, pd.Timestamp("2024-10-26 11:00", tz="UTC"))  # 13:00 local
    assert before == pd.Timestamp("2024-10-26 22:00", tz="UTC")  # local midnight, CEST
    assert after == pd.Timestamp("2024-10-27 23:00", tz="UTC")  # end of the 25-h Sunday, CET
    assert after - before == pd.Timedelta(hours=25)
    tou = Tariff.model_validate(LISBON_TOU)
    assert tou.rule == "all" and known_until(tou, pd.Timestamp("2024-01-01", tz="UTC")).year > 2200


def test_prices_ahead_hide_what_is_not_published(tmp_path):
    frame = day_ahead_prices("2024-03-01", 4, 900, np.random.default_rng(3), timezone="Europe/Brussels")
    path = write_price_series(frame, tmp_path / "da.csv")
    tariff = Tariff.model_validate(
        {"series": {"file": str(path), "column": "price_eur_per_mwh"}, "timezone": "Europe/Brussels"}
    )
    book = PriceBook.of(tariff)
    now = pd.Timestamp("2024-03-02 09:00", tz="UTC")  # 10:00 CET: tomorrow not yet published
    shown, known = prices_ahead(book, now, 900, 4 * 24)
    starts = now + pd.to_timedelta(np.arange(4 * 24 + 1) * 900, unit="s")
    true = book.step_prices(starts, 900)
    assert known.sum() == 4 * 14  # 10:00 → 24:00 local
    assert np.allclose(shown[known], true[known])
    assert np.allclose(shown[~known], book.step_prices(starts[~known] - pd.Timedelta(days=1), 900))
    assert not np.allclose(shown[~known], true[~known])
    shown2, known2 = prices_ahead(book, pd.Timestamp("2024-03-02 12:00", tz="UTC"), 900, 4 * 24)
    assert known2.all()


def test_generated_day_ahead_prices_have_the_markets_shape():
    frame = day_ahead_prices("2024-01-01", 7 * 8, 900, np.random.default_rng(7), timezone="Europe/Madrid")
    again = day_ahead_prices("2024-01-01", 7 * 8, 900, np.random.default_rng(7), timezone="Europe/Madrid")
    assert frame.equals(again)
    assert len(frame) == 56 * 96 and frame["timestamp"].dt.tz is not None
    local = pd.DatetimeIndex(frame["timestamp"]).tz_convert("Europe/Madrid")
    p = frame["price_eur_per_mwh"].to_numpy()
    hour = local.hour
    assert p[(hour >= 18) & (hour < 21)].mean() > 1.4 * p[(hour >= 2) & (hour < 5)].mean()
    assert p[(hour >= 12) & (hour < 15)].mean() < p[(hour >= 8) & (hour < 10)].mean()
    weekday = local.day_of_week
    assert p[weekday >= 5].mean() < 0.95 * p[weekday < 5].mean()
    assert 0.7 * 85 < p.mean() < 1.3 * 85
    daily = pd.Series(p, index=local.tz_localize(None)).resample("1D").mean()
    assert 0.05 < np.std(np.diff(np.log(daily.to_numpy()))) < 0.4  # day-to-day volatility of a market


def test_demand_charge_takes_each_local_months_peak():
    tariff = Tariff.model_validate({**LISBON_TOU, "demand_charge_per_kw_month": 2.0})
    t = pd.date_range("2024-01-31 22:00", periods=4, freq="1h", tz="UTC")  # Lisbon = UTC in winter
    assert demand_charge(tariff, t, [100.0, 300.0, 50.0, 80.0]) == 2.0 * (300 + 80)


def test_price_feed_gives_an_observation_the_prices_ahead():
    from wetwell.tariff import price_feed

    tariff = Tariff.model_validate(LISBON_TOU)
    feed = price_feed(PriceBook.of(tariff), pd.Timestamp("2024-04-01 05:30", tz="UTC"), 1800, 3)
    # 06:30, 07:00, 07:30, 08:00 local (WEST): off-peak, then the 08:00-22:00 peak from 07:00 UTC
    assert np.allclose(feed(0), [0.10, 0.10, 0.10, 0.20])
    assert np.allclose(feed(2), [0.10, 0.20, 0.20, 0.20])


def test_prices_command_writes_a_series_the_station_file_can_read(tmp_path):
    from typer.testing import CliRunner

    from wetwell.cli import app

    out = tmp_path / "prices.csv"
    res = CliRunner().invoke(
        app, ["prices", "--out", str(out), "--days", "3", "--step-s", "3600", "--seed", "2"]
    )
    assert res.exit_code == 0, res.output
    tariff = Tariff.model_validate(
        {
            "timezone": "Europe/Madrid",
            "series": {"file": str(out), "column": "price_eur_per_mwh", "unit": "per_mwh"},
        }
    )
    book = PriceBook.of(tariff)
    assert len(book.series) == 72 and 0.02 < book.series.mean() < 0.2  # EUR/kWh
    bad = CliRunner().invoke(app, ["prices", "--out", str(out), "--step-s", "7"])
    assert bad.exit_code != 0 and "dt_s divide a day" in str(bad.exception)


def test_price_rows_agree_with_prices_ahead_at_every_moment(tmp_path):
    from wetwell.tariff import price_rows

    frame = day_ahead_prices("2024-10-24", 6, 900, np.random.default_rng(4), timezone="Europe/Brussels")
    path = write_price_series(frame, tmp_path / "da.csv")
    tariff = Tariff.model_validate(
        {"series": {"file": str(path), "column": "price_eur_per_mwh"}, "timezone": "Europe/Brussels"}
    )
    book = PriceBook.of(tariff)
    moments = pd.date_range("2024-10-26 00:00", "2024-10-27 23:00", freq="37min", tz="UTC")  # across DST
    rows = price_rows(book, moments, 900, 40)
    for i, m in enumerate(moments):
        np.testing.assert_allclose(rows[i], prices_ahead(book, m, 900, 40)[0])
