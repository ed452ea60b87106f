"""Tests of nnems.data.profiles: validation, gap repair, interpolation, gains and assembly."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from nnems.data.profiles import (
    ImplausibleInputError,
    PlausibilitySettings,
    ProfileReport,
    _daily_peaks,  # documented helper of the irradiance test
    build_profiles,
    check_plausibility,
    draw_irradiance_gains,
    rescale_load,
    to_resolution,
    validate_hourly,
    write_profiles,
)
from nnems.data.readers import InputDataError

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


def test_irradiance_unit_with_superscript_two_is_w_per_m2() -> None:
    _, repairs = validate(day_of(), unit="W/m²")
    assert repairs == []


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
    with caplog.at_level(logging.WARNING, logger="nnems.data.profiles"):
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


def build(raw_files: tuple[Path, Path], seed: int = 3) -> tuple[pd.DataFrame, ProfileReport]:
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
    profiles, report = build(raw_files)
    assert list(profiles.columns) == [
        "time", "irr_1", "irr_2", "irr_3", "P_pv_1", "P_pv_2", "P_pv_3", "load_pu",
    ]  # fmt: skip
    assert len(profiles) == 288
    assert str(profiles["time"].dt.tz) == "UTC"
    assert report.repairs == []
    assert report.accepted == []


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


# --- plausibility ------------------------------------------------------------------------

MAY_END = pd.Timestamp("2020-06-01T00:00Z")


def shipped(repo: Path, quantity: str) -> Path:
    return repo / f"data/raw/{quantity}_trondheim_2020-05.csv"


def copy_with(source: Path, target: Path, value_of) -> Path:
    """The plain file ``source`` with each value replaced by ``value_of(time, value)``."""
    lines = source.read_text().splitlines()
    out = [lines[0]]
    for text in lines[1:]:
        stamp, value = text.split(",")
        out.append(f"{stamp},{value_of(stamp, float(value))}")
    target.write_text("\n".join(out) + "\n")
    return target


def build_may(
    repo: Path,
    *,
    irradiance: Path | None = None,
    load: Path | None = None,
    plausibility: PlausibilitySettings | None = None,
    load_rescale: tuple[float, float] | None = (0.85, 1.5),
) -> tuple[pd.DataFrame, ProfileReport]:
    """The whole of May through build_profiles, the shipped files unless replaced."""
    return build_profiles(
        irradiance_path=irradiance or shipped(repo, "irradiance"),
        irradiance_format="plain",
        load_path=load or shipped(repo, "load"),
        load_format="plain",
        irradiance_timezone=None,
        load_timezone=None,
        period_start=START,
        period_end=MAY_END,
        step_minutes=60,
        max_gap_hours=3,
        n_dg=3,
        gain_low=1.0,
        gain_high=1.14,
        seed=3,
        load_rescale=load_rescale,
        c1=0.3072,
        c2=-2.1944,
        n_panels=232,
        plausibility=plausibility,
    )


def mistyped_load(repo: Path, tmp_path: Path, value: str) -> Path:
    """The shipped load with the hour 2020-05-03 14:00Z replaced by ``value``."""
    return copy_with(
        shipped(repo, "load"),
        tmp_path / "load.csv",
        lambda stamp, v: value if stamp.startswith("2020-05-03T14:00") else v,
    )


def kw_per_m2_irradiance(repo: Path, tmp_path: Path) -> Path:
    """The shipped irradiance divided by 1000, still under its W/m2 header."""
    return copy_with(shipped(repo, "irradiance"), tmp_path / "irr.csv", lambda _, v: v / 1000)


def zero_irradiance(repo: Path, tmp_path: Path) -> Path:
    return copy_with(shipped(repo, "irradiance"), tmp_path / "irr.csv", lambda _, v: 0.0)


def constant_load(repo: Path, tmp_path: Path) -> Path:
    return copy_with(shipped(repo, "load"), tmp_path / "load.csv", lambda _, v: 1.0)


def test_default_settings_are_config_yaml_s(default_config: dict) -> None:
    from_config = PlausibilitySettings.from_config(default_config["profiles"]["plausibility"])
    assert from_config == PlausibilitySettings()


def test_shipped_data_passes_every_check_with_the_config(default_config: dict, repo: Path) -> None:
    settings = PlausibilitySettings.from_config(default_config["profiles"]["plausibility"])
    profiles, report = build_may(repo, plausibility=settings)
    assert (report.repairs, report.accepted) == ([], [])
    assert profiles["load_pu"].median() == pytest.approx(1.19, abs=0.01)


@pytest.mark.parametrize(("typed", "shown"), [("890.864", "890.864"), ("1e6", "1e\\+06")])
def test_one_mistyped_load_hour_is_refused_naming_time_and_value(
    repo: Path, tmp_path: Path, typed: str, shown: str
) -> None:
    load = mistyped_load(repo, tmp_path, typed)
    with pytest.raises(
        ImplausibleInputError,
        match=f"load.csv: load {shown} at 2020-05-03T14:00Z is [0-9]+ robust deviations "
        "from the median 1.19 pu.*profiles.plausibility.accept",
    ):
        build_may(repo, load=load)


def test_irradiance_in_kw_per_m2_under_a_w_per_m2_header_is_refused(
    repo: Path, tmp_path: Path
) -> None:
    with pytest.raises(
        ImplausibleInputError,
        match="irr.csv: irradiance never reaches 10 W/m2.*1.0827 at 2020-05-09T11:00Z.*kW/m2",
    ):
        build_may(repo, irradiance=kw_per_m2_irradiance(repo, tmp_path))


def test_all_zero_irradiance_month_is_refused(repo: Path, tmp_path: Path) -> None:
    with pytest.raises(
        ImplausibleInputError,
        match="irr.csv: irradiance is 0 W/m2 at every hour from 2020-05-01T00:00Z to "
        "2020-06-01T00:00Z",
    ):
        build_may(repo, irradiance=zero_irradiance(repo, tmp_path))


def test_constant_load_is_refused(repo: Path, tmp_path: Path) -> None:
    with pytest.raises(ImplausibleInputError, match="load.csv: load is 1 pu at every hour"):
        build_may(repo, load=constant_load(repo, tmp_path))


def test_load_in_w_under_a_pu_header_is_refused(repo: Path, tmp_path: Path) -> None:
    load = copy_with(shipped(repo, "load"), tmp_path / "load.csv", lambda _, v: v * 1000)
    with pytest.raises(ImplausibleInputError, match="load median 1187.28 pu is outside"):
        build_may(repo, load=load)


@pytest.mark.parametrize(
    ("make", "quantity", "rescale", "found"),
    [
        (lambda r, t: mistyped_load(r, t, "890.864"), "load", (0.85, 1.5), "890.864 at"),
        (lambda r, t: mistyped_load(r, t, "1e6"), "load", (0.85, 1.5), "1e+06 at"),
        (kw_per_m2_irradiance, "irradiance", (0.85, 1.5), "never reaches"),
        (zero_irradiance, "irradiance", (0.85, 1.5), "is 0 W/m2 at every hour"),
        (constant_load, "load", None, "is 1 pu at every hour"),
    ],
)
def test_accept_switch_passes_a_flagged_series_with_a_warning(
    repo: Path,
    tmp_path: Path,
    caplog: pytest.LogCaptureFixture,
    make,
    quantity: str,
    rescale,
    found: str,
) -> None:
    path = make(repo, tmp_path)
    files = {quantity: path}
    with caplog.at_level(logging.WARNING, logger="nnems.data.profiles"):
        profiles, report = build_may(
            repo,
            **files,
            load_rescale=rescale,
            plausibility=PlausibilitySettings(accept=(quantity,)),
        )
    assert len(report.accepted) == 1
    assert report.accepted[0].startswith(f"{path}: accepted by profiles.plausibility.accept")
    assert found in report.accepted[0]
    assert report.accepted[0] in caplog.text
    assert len(profiles) == 31 * 24


def test_accepting_one_quantity_does_not_accept_the_other(repo: Path, tmp_path: Path) -> None:
    load = mistyped_load(repo, tmp_path, "890.864")
    with pytest.raises(ImplausibleInputError, match="890.864"):
        build_may(repo, load=load, plausibility=PlausibilitySettings(accept=("irradiance",)))


def test_accepted_constant_load_that_rescale_cannot_map_names_file_and_key(
    repo: Path, tmp_path: Path
) -> None:
    load = constant_load(repo, tmp_path)
    with pytest.raises(
        InputDataError, match="load.csv: load is constant.*profiles.load.rescale_pu"
    ):
        build_may(repo, load=load, plausibility=PlausibilitySettings(accept=("load",)))


def may_of_days(peaks: np.ndarray) -> pd.Series:
    """Hourly irradiance: each day a half-sine from 04:00 to 20:00 UTC with the given peak."""
    hours = np.arange(24)
    shape = np.clip(np.sin(np.pi * (hours - 4) / 16.0), 0.0, None)
    return hourly(np.concatenate([peak * shape for peak in peaks]))


def check(series: pd.Series, quantity: str = "irradiance", unit: str = "W/m2") -> list[str]:
    return check_plausibility(
        series,
        unit,
        name=quantity,
        path="data.csv",
        quantity=quantity,
        settings=PlausibilitySettings(),
    )


def test_irradiance_test_is_not_blind_in_a_dark_month() -> None:
    # Dim month: peaks of 60..140 W/m2; one hour of 900 W/m2 stays under the 1400 W/m2
    # bound but is far beyond what any day reaches (18 robust deviations).
    peaks = 100.0 + 40.0 * np.sin(np.arange(31))
    series = may_of_days(peaks)
    assert check(series) == []
    series["2020-05-10T12:00Z"] = 900.0
    with pytest.raises(
        ImplausibleInputError, match="irradiance 900 at 2020-05-10T12:00Z is [0-9]+ robust"
    ):
        check(series)


def test_irradiance_test_does_not_flag_a_lone_clear_noon_in_an_overcast_month() -> None:
    # Mostly night zeros and overcast days (peaks 60..450 W/m2), one clear day: the MAD of
    # all hours is 0 and that of the non-zero hours small, yet a clear noon is a daily peak.
    peaks = np.random.default_rng(1).permutation(np.geomspace(60.0, 450.0, 31))
    peaks[5] = 900.0
    assert check(may_of_days(peaks)) == []


def test_daily_peaks_split_at_the_darkest_hour_not_at_utc_midnight() -> None:
    # A site near 180 deg: solar noon at 00:00 UTC, so a UTC date holds one day's noon
    # and the next day's morning; split there, a dim day would take its neighbour's peak.
    peaks = np.array([800.0, 200.0, 700.0, 300.0, 600.0])
    series = may_of_days(peaks)
    series.index = series.index - pd.Timedelta(hours=12)
    assert _daily_peaks(series).round(6).tolist() == peaks.tolist()


def test_load_below_the_median_is_an_outlier_too() -> None:
    load = hourly(1.0 + 0.05 * np.sin(np.arange(745) * 2 * np.pi / 24))
    load.iloc[300] = 1.0e-4  # 0.0001 typed for a p.u. load of about 1
    with pytest.raises(ImplausibleInputError, match="load 0.0001 at 2020-05-13T12:00Z"):
        check(load, quantity="load", unit="pu")


def test_load_in_kw_is_not_level_checked() -> None:
    assert check(hourly(2500.0 + np.arange(745) % 24), quantity="load", unit="kW") == []


@pytest.mark.parametrize(
    ("change", "key"),
    [
        ({"accept": ("pv",)}, "accept"),
        ({"load_pu_median_range": (5.0, 0.05)}, "load_pu_median_range"),
        ({"max_robust_deviations": {"irradiance": 15.0, "load": 0.0}}, "max_robust_deviations"),
        ({"max_robust_deviations": {"load": 10.0}}, "max_robust_deviations"),
    ],
)
def test_bad_plausibility_settings_are_named(change: dict, key: str) -> None:
    with pytest.raises(ValueError, match=f"profiles.plausibility.{key}"):
        PlausibilitySettings(**change)
