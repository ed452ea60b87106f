"""Tests of nnems.profiles: validation, gap repair, interpolation, gains and assembly."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from nnems.profiles import (
    build_profiles,
    draw_irradiance_gains,
    rescale_load,
    to_resolution,
    validate_hourly,
    write_profiles,
)
from nnems.readers import InputDataError

START = pd.Timestamp("2020-05-01T00:00Z")
END = pd.Timestamp("2020-06-01T00:00Z")  # exclusive end of the 5-minute steps
DAY_END = pd.Timestamp("2020-05-02T00:00Z")


def hourly(values: list[float] | np.ndarray, start: pd.Timestamp = START) -> pd.Series:
    index = pd.date_range(start, periods=len(values), freq="1h", name="time")
    return pd.Series(np.asarray(values, dtype=float), index=index)


def validate(series: pd.Series, unit: str = "W/m2", quantity: str = "irradiance", **kw):
    arguments = {
        "name": quantity,
        "path": "data.csv",
        "quantity": quantity,
        "period_start": START,
        "period_end": DAY_END,
        "max_gap_hours": 3,
    }
    arguments.update(kw)
    return validate_hourly(series, unit, **arguments)


def day_of(value: float = 100.0) -> pd.Series:
    """25 hourly samples covering 2020-05-01 00:00Z to 2020-05-02 00:00Z."""
    return hourly(np.full(25, value))


def write_plain(path: Path, header: str, series: pd.Series) -> Path:
    lines = [f"time,{header}"] + [f"{t.isoformat()},{v}" for t, v in series.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


# --- to_resolution -----------------------------------------------------------------------


def test_may_at_5_minutes_has_8928_steps() -> None:
    series = hourly(np.arange(745.0))
    assert len(to_resolution(series, START, END, 5)) == 31 * 288


def test_interpolation_is_linear_between_hours() -> None:
    series = hourly([0.0, 120.0, 60.0])
    result = to_resolution(series, START, START + pd.Timedelta(hours=2), 5)
    # 00:20 is one third of the way from 0 to 120; 01:30 halfway from 120 to 60.
    assert result[pd.Timestamp("2020-05-01T00:20Z")] == pytest.approx(40.0, abs=1e-12)
    assert result[pd.Timestamp("2020-05-01T01:30Z")] == pytest.approx(90.0, abs=1e-12)


def test_interpolation_refuses_a_series_not_covering_the_period() -> None:
    with pytest.raises(ValueError, match="does not cover"):
        to_resolution(hourly([1.0, 2.0]), START, START + pd.Timedelta(hours=2), 5)


# --- validate_hourly ---------------------------------------------------------------------


def test_valid_series_passes_unchanged_without_repairs() -> None:
    series, repairs = validate(day_of(100.0))
    assert repairs == []
    assert len(series) == 25
    assert (series == 100.0).all()


def test_duplicated_timestamp_raises_naming_it() -> None:
    series = day_of()
    series = pd.concat([series.iloc[:5], series.iloc[4:]])
    with pytest.raises(InputDataError, match="duplicated timestamp 2020-05-01T04:00Z"):
        validate(series)


def test_non_monotonic_timestamps_raise_naming_them() -> None:
    series = day_of()
    order = list(range(25))
    order[6], order[7] = order[7], order[6]
    with pytest.raises(InputDataError, match="2020-05-01T06:00Z follows 2020-05-01T07:00Z"):
        validate(series.iloc[order])


def test_irradiance_above_1400_raises_naming_the_time() -> None:
    series = day_of()
    series.iloc[12] = 1500.0
    with pytest.raises(InputDataError, match="1500 at 2020-05-01T12:00Z"):
        validate(series)


def test_negative_irradiance_raises() -> None:
    series = day_of()
    series.iloc[3] = -1.0
    with pytest.raises(InputDataError, match="-1 at 2020-05-01T03:00Z"):
        validate(series)


def test_negative_load_raises() -> None:
    series = day_of(1.0)
    series.iloc[8] = -0.1
    with pytest.raises(InputDataError, match="load -0.1 at 2020-05-01T08:00Z is negative"):
        validate(series, unit="pu", quantity="load")


def test_irradiance_in_kw_is_the_wrong_unit() -> None:
    with pytest.raises(InputDataError, match="unit 'kW' does not fit irradiance"):
        validate(day_of(), unit="kW")


def test_load_in_mw_is_accepted() -> None:
    _, repairs = validate(day_of(1000.0), unit="MW", quantity="load")
    assert repairs == []


def test_span_not_reaching_the_period_end_raises() -> None:
    with pytest.raises(InputDataError, match="does not cover 2020-05-01T00:00Z to 2020-05-02"):
        validate(day_of().iloc[:-1])


def test_span_starting_late_raises() -> None:
    with pytest.raises(InputDataError, match="does not cover"):
        validate(day_of().iloc[1:])


def test_two_hour_gap_is_filled_linearly_and_reported(caplog: pytest.LogCaptureFixture) -> None:
    series = hourly(np.arange(25.0) * 10.0)
    holed = series.drop(series.index[[5, 6]])
    with caplog.at_level(logging.WARNING, logger="nnems.profiles"):
        repaired, repairs = validate(holed, max_gap_hours=3)
    assert repaired.tolist() == series.tolist()
    assert len(repairs) == 1
    assert "2 missing/NaN hour(s) 2020-05-01T05:00Z to 2020-05-01T06:00Z" in repairs[0]
    assert repairs[0] in caplog.text


def test_nan_values_are_filled_like_missing_hours() -> None:
    series = hourly(np.arange(25.0))
    series.iloc[10] = np.nan
    repaired, repairs = validate(series)
    assert repaired.iloc[10] == 10.0
    assert "2020-05-01T10:00Z to 2020-05-01T10:00Z" in repairs[0]


def test_five_hour_gap_raises_naming_the_range() -> None:
    series = day_of()
    holed = series.drop(series.index[8:13])
    with pytest.raises(
        InputDataError, match="5 missing/NaN hour.*2020-05-01T08:00Z to 2020-05-01T12:00Z"
    ):
        validate(holed, max_gap_hours=3)


def test_nan_at_the_period_edge_cannot_be_interpolated() -> None:
    series = day_of()
    series.iloc[0] = np.nan
    with pytest.raises(InputDataError, match="edge"):
        validate(series)


def test_half_hourly_samples_raise() -> None:
    index = pd.date_range(START, DAY_END, freq="30min", name="time")
    with pytest.raises(InputDataError, match="not on the hour"):
        validate(pd.Series(1.0, index=index))


def test_data_outside_the_period_is_dropped() -> None:
    series = hourly(np.ones(30), start=START - pd.Timedelta(hours=2))
    validated, _ = validate(series)
    assert validated.index[0] == START and validated.index[-1] == DAY_END


# --- gains and load ----------------------------------------------------------------------


def test_gains_lie_in_their_range() -> None:
    gains = draw_irradiance_gains(day_of().index, 3, 1.0, 1.14, seed=7)
    assert list(gains.columns) == ["g_1", "g_2", "g_3"]
    assert ((gains >= 1.0) & (gains <= 1.14)).all().all()


def test_gains_are_reproducible_by_seed() -> None:
    index = day_of().index
    first = draw_irradiance_gains(index, 3, 1.0, 1.14, seed=7)
    assert first.equals(draw_irradiance_gains(index, 3, 1.0, 1.14, seed=7))
    assert not first.equals(draw_irradiance_gains(index, 3, 1.0, 1.14, seed=8))


def test_rescale_maps_min_and_max() -> None:
    load = hourly([2000.0, 3000.0, 2500.0, 4000.0])
    result = rescale_load(load, "MW", (0.85, 1.5))
    assert result.min() == pytest.approx(0.85)
    assert result.max() == pytest.approx(1.5)
    assert result.iloc[1] == pytest.approx(0.85 + 0.65 / 2)


def test_rescale_is_idempotent_on_data_in_range() -> None:
    load = hourly([0.85, 1.2, 1.5, 1.0])
    assert rescale_load(load, "pu", (0.85, 1.5)).tolist() == load.tolist()


def test_no_rescale_requires_pu() -> None:
    with pytest.raises(ValueError, match="load_rescale"):
        rescale_load(hourly([1.0, 2.0]), "kW", None)


# --- build_profiles / write_profiles -----------------------------------------------------


@pytest.fixture
def raw_files(tmp_path: Path) -> tuple[Path, Path]:
    hours = np.arange(25)
    # Night at 0 and 24 h, a bell in between, like a (short) day.
    irradiance = hourly(np.round(800.0 * np.clip(np.sin(np.pi * hours / 24.0), 0, None), 1))
    irradiance.iloc[[0, 1, 23, 24]] = 0.0
    load = hourly(1.0 + 0.1 * np.cos(2 * np.pi * hours / 24.0))
    return (
        write_plain(tmp_path / "irr.csv", "irradiance [W/m2]", irradiance),
        write_plain(tmp_path / "load.csv", "load [kW]", load),
    )


def build(raw_files: tuple[Path, Path], seed: int = 3) -> tuple[pd.DataFrame, list[str]]:
    irradiance_path, load_path = raw_files
    return build_profiles(
        irradiance_path=irradiance_path,
        irradiance_format="plain",
        load_path=load_path,
        load_format="plain",
        irradiance_timezone=None,
        load_timezone=None,
        period_start=START,
        period_end=DAY_END,
        step_minutes=5,
        max_gap_hours=3,
        n_dg=3,
        gain_low=1.0,
        gain_high=1.14,
        seed=seed,
        load_rescale=(0.85, 1.5),
        c1=0.3072,
        c2=-2.1944,
        n_panels=232,
    )


def test_build_profiles_has_the_documented_columns(raw_files: tuple[Path, Path]) -> None:
    profiles, repairs = build(raw_files)
    assert list(profiles.columns) == [
        "time", "irr_1", "irr_2", "irr_3", "P_pv_1", "P_pv_2", "P_pv_3", "load_pu",
    ]  # fmt: skip
    assert len(profiles) == 288
    assert str(profiles["time"].dt.tz) == "UTC"
    assert repairs == []


def test_pv_power_is_never_negative(raw_files: tuple[Path, Path]) -> None:
    profiles, _ = build(raw_files)
    pv = profiles[["P_pv_1", "P_pv_2", "P_pv_3"]]
    assert (pv >= 0.0).all().all()
    # At night the line's negative intercept must not leak through.
    assert (pv.iloc[:12] == 0.0).all().all()


def test_pv_power_follows_the_panel_line(raw_files: tuple[Path, Path]) -> None:
    profiles, _ = build(raw_files)
    noon = profiles.iloc[144]
    assert noon["P_pv_2"] == pytest.approx((0.3072 * noon["irr_2"] - 2.1944) * 0.232)


def test_load_is_rescaled_to_the_paper_range(raw_files: tuple[Path, Path]) -> None:
    profiles, _ = build(raw_files)
    assert profiles["load_pu"].max() == pytest.approx(1.5)
    assert profiles["load_pu"].min() == pytest.approx(0.85, abs=1e-3)


def test_write_profiles_is_byte_reproducible(raw_files: tuple[Path, Path], tmp_path: Path) -> None:
    profiles, _ = build(raw_files)
    first = write_profiles(profiles, tmp_path / "a" / "profiles.parquet").read_bytes()
    second = write_profiles(profiles, tmp_path / "b" / "profiles.parquet").read_bytes()
    assert first == second
    assert pd.read_parquet(tmp_path / "a" / "profiles.parquet").equals(profiles)


def test_write_profiles_leaves_no_temporary_file(
    raw_files: tuple[Path, Path], tmp_path: Path
) -> None:
    profiles, _ = build(raw_files)
    write_profiles(profiles, tmp_path / "out" / "profiles.parquet")
    assert [p.name for p in (tmp_path / "out").iterdir()] == ["profiles.parquet"]
