"""From raw hourly files to the 5-minute irradiance, PV power and load profiles of the OPF.

The steps, as :func:`build_profiles` chains them:

1. read each file (:mod:`nnems.readers`);
2. validate it over the period and repair short gaps (:func:`validate_hourly`);
3. bring the load to per unit of the rated load (:func:`rescale_load`);
4. draw one irradiance gain per DG and hourly sample (:func:`draw_irradiance_gains`),
   before the interpolation, as MODEL.md's default says;
5. interpolate linearly to the OPF's resolution (:func:`to_resolution`);
6. PV power per DG from the paper's linear panel model (:func:`nnems.pv.panel_power`).
"""

from __future__ import annotations

import logging
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from nnems.pv import array_power_kw
from nnems.readers import InputDataError, read_profile

logger = logging.getLogger(__name__)

__all__ = [
    "build_profiles",
    "draw_irradiance_gains",
    "rescale_load",
    "to_resolution",
    "validate_hourly",
    "write_profiles",
]

IRRADIANCE_MAX = 1400.0  # [W/m2] above any terrestrial hourly GHI; larger is a file error
IRRADIANCE_UNITS = {"W/m2": "W/m2", "W/m^2": "W/m2", "W m-2": "W/m2"}
LOAD_UNITS = {"pu": "pu", "p.u.": "pu", "W": "W", "kW": "kW", "MW": "MW"}
QUANTITIES = ("irradiance", "load")
_HOUR = pd.Timedelta(hours=1)


def _when(time: pd.Timestamp) -> str:
    return time.strftime("%Y-%m-%dT%H:%MZ")


def _hourly_window(
    period_start: pd.Timestamp | str, period_end: pd.Timestamp | str
) -> tuple[pd.Timestamp, pd.Timestamp]:
    """Hours the data must cover: period_start floored, period_end ceiled to the hour."""
    start, end = pd.Timestamp(period_start), pd.Timestamp(period_end)
    if start.tzinfo is None or end.tzinfo is None:
        raise ValueError("period_start and period_end must be tz-aware (e.g. '...+00:00')")
    start, end = start.tz_convert("UTC"), end.tz_convert("UTC")
    if end <= start:
        raise ValueError(f"period_end {end} is not after period_start {start}")
    return start.floor("h"), end.ceil("h")


def validate_hourly(
    series: pd.Series,
    unit: str,
    *,
    name: str,
    path: str | Path,
    quantity: str,
    period_start: pd.Timestamp | str,
    period_end: pd.Timestamp | str,
    max_gap_hours: int,
) -> tuple[pd.Series, list[str]]:
    """Check an hourly profile over a period and fill short gaps by linear interpolation.

    The data must cover every hour from ``period_start`` (floored to the hour) to
    ``period_end`` (ceiled to the hour): with ``period_end`` the exclusive end of the
    5-minute steps, the last hour is the end of the hour enclosing the last step, which the
    interpolation needs. Data outside that window is dropped after the structural checks.

    Checks, each raising :class:`nnems.readers.InputDataError` with file, name and time:
    a unit that does not fit the quantity (irradiance: W/m2; load: pu, W, kW or MW);
    duplicated timestamps; timestamps not increasing; timestamps off the hour or spaced
    by other than whole hours (e.g. 30-minute data); irradiance outside [0, 1400] W/m2;
    negative load; a window not covered; a run of missing or NaN hours longer than
    ``max_gap_hours`` or touching the window's edge (nothing to interpolate from).

    Parameters
    ----------
    series : pandas.Series
        Values on a tz-aware ``DatetimeIndex``.
    unit : str
        The unit the file states.
    name : str
        Label of the profile in messages (e.g. ``"irradiance"``).
    path : str or pathlib.Path
        The file the series came from, for messages.
    quantity : {"irradiance", "load"}
        Selects the unit and range checks.
    period_start, period_end : pandas.Timestamp or str
        The period of the 5-minute steps, tz-aware; ``period_end`` exclusive.
    max_gap_hours : int
        Longest run of missing or NaN hours that is filled [h].

    Returns
    -------
    series : pandas.Series
        Hourly values on every hour of the window, UTC index named ``time``.
    repairs : list of str
        One message per filled run, naming the time range; each is also logged as a
        warning.
    """
    if quantity not in QUANTITIES:
        raise ValueError(f"quantity must be one of {QUANTITIES}, got {quantity!r}")
    where = f"{path}: {name}"
    allowed = IRRADIANCE_UNITS if quantity == "irradiance" else LOAD_UNITS
    if unit not in allowed:
        raise InputDataError(
            f"{where}: unit {unit!r} does not fit {quantity}; expected one of {sorted(allowed)}"
        )
    if not isinstance(series.index, pd.DatetimeIndex) or series.index.tz is None:
        raise InputDataError(f"{where}: index must be tz-aware timestamps")
    values = series.astype(float).copy()
    values.index = values.index.tz_convert("UTC").rename("time")
    times = values.index

    duplicated = times[times.duplicated()]
    if len(duplicated):
        raise InputDataError(
            f"{where}: duplicated timestamp {_when(duplicated[0])}"
            f" ({len(duplicated)} duplicate(s) in all)"
        )
    backwards = np.flatnonzero(np.diff(times.asi8) < 0)
    if len(backwards):
        i = backwards[0] + 1
        raise InputDataError(
            f"{where}: timestamps not increasing: {_when(times[i])} follows {_when(times[i - 1])}"
        )
    off_hour = times[times != times.floor("h")]
    if len(off_hour):
        raise InputDataError(
            f"{where}: timestamp {_when(off_hour[0])} is not on the hour; "
            "hourly data is expected (sub-hourly spacing?)"
        )

    window_start, window_end = _hourly_window(period_start, period_end)
    values = values[(values.index >= window_start) & (values.index <= window_end)]
    _check_range(values, quantity, where)
    if values.empty or values.index[0] > window_start or values.index[-1] < window_end:
        found = (
            "no data"
            if values.empty
            else f"data from {_when(values.index[0])} to {_when(values.index[-1])}"
        )
        raise InputDataError(
            f"{where}: does not cover {_when(window_start)} to {_when(window_end)} ({found})"
        )

    grid = pd.date_range(window_start, window_end, freq="1h", name="time")
    values = values.reindex(grid)
    repairs = _fill_gaps(values, where, max_gap_hours)
    return values, repairs


def _check_range(values: pd.Series, quantity: str, where: str) -> None:
    if quantity == "irradiance":
        bad = (values < 0.0) | (values > IRRADIANCE_MAX)
        rule = f"outside [0, {IRRADIANCE_MAX:g}] W/m2"
    else:
        bad = values < 0.0
        rule = "negative"
    if bad.any():
        first = values.index[bad.to_numpy()][0]
        raise InputDataError(
            f"{where}: {quantity} {values[first]:g} at {_when(first)} is {rule}"
            f" ({int(bad.sum())} value(s) in all)"
        )


def _fill_gaps(values: pd.Series, where: str, max_gap_hours: int) -> list[str]:
    """Interpolate runs of NaN of at most ``max_gap_hours`` in place; raise for others."""
    missing = values.isna().to_numpy()
    if not missing.any():
        return []
    # Runs of consecutive missing samples: starts where missing begins, ends where it stops.
    edges = np.diff(np.concatenate(([0], missing.astype(np.int8), [0])))
    run_starts, run_stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    repairs = []
    for first, stop in zip(run_starts, run_stops, strict=True):
        span = f"{_when(values.index[first])} to {_when(values.index[stop - 1])}"
        hours = stop - first
        if first == 0 or stop == len(values):
            raise InputDataError(
                f"{where}: {hours} missing/NaN hour(s) {span} at the edge of the period; "
                "cannot interpolate"
            )
        if hours > max_gap_hours:
            raise InputDataError(
                f"{where}: gap of {hours} missing/NaN hour(s) {span} is longer than "
                f"max_gap_hours = {max_gap_hours}"
            )
        repairs.append(
            f"{where}: filled {hours} missing/NaN hour(s) {span} by linear interpolation"
        )
    filled = values.interpolate(method="time", limit_area="inside")
    values[:] = filled.to_numpy()
    for message in repairs:
        logger.warning(message)
    return repairs


def to_resolution(
    series: pd.Series,
    period_start: pd.Timestamp | str,
    period_end: pd.Timestamp | str,
    step_minutes: int,
) -> pd.Series:
    """Linear interpolation of an hourly series to ``step_minutes`` over [start, end).

    Parameters
    ----------
    series : pandas.Series
        Values on a UTC index that covers the period, without NaN.
    period_start, period_end : pandas.Timestamp or str
        Tz-aware; ``period_end`` is exclusive (May 2020 at 5 min gives 31 * 288 = 8928
        steps).
    step_minutes : int
        Resolution of the result [min].

    Returns
    -------
    pandas.Series
        Interpolated values on a UTC index named ``time``.
    """
    start, end = pd.Timestamp(period_start), pd.Timestamp(period_end)
    steps = pd.date_range(start, end, freq=f"{step_minutes}min", inclusive="left", name="time")
    steps = steps.tz_convert("UTC")
    known = series.index.tz_convert("UTC")
    if series.isna().any():
        raise ValueError("series has NaN; validate (and fill) it first")
    if steps[0] < known[0] or steps[-1] > known[-1]:
        raise ValueError(
            f"series from {known[0]} to {known[-1]} does not cover {steps[0]} to {steps[-1]}"
        )
    interpolated = np.interp(
        steps.asi8.astype(np.float64), known.asi8.astype(np.float64), series.to_numpy(float)
    )
    return pd.Series(interpolated, index=steps, name=series.name)


def draw_irradiance_gains(
    hourly_index: pd.DatetimeIndex, n_dg: int, low: float, high: float, seed: int
) -> pd.DataFrame:
    """Random irradiance gain per DG and hourly sample, uniform in [low, high].

    The paper scales one irradiance profile by random gains to get unequal irradiation at
    the DGs; it does not say how often. Default (MODEL.md): per DG and per hourly sample,
    before the interpolation, so the gains vary smoothly between hours.

    Parameters
    ----------
    hourly_index : pandas.DatetimeIndex
        The hourly samples.
    n_dg : int
        Number of DGs.
    low, high : float
        Range of the gains [-].
    seed : int
        Seed of :func:`numpy.random.default_rng`; the same seed gives the same gains.

    Returns
    -------
    pandas.DataFrame
        Columns ``g_1`` .. ``g_<n_dg>`` [-] on ``hourly_index``.
    """
    if n_dg < 1:
        raise ValueError(f"n_dg must be >= 1, got {n_dg}")
    if not low <= high:
        raise ValueError(f"gain range [{low}, {high}] is empty")
    rng = np.random.default_rng(seed)
    gains = rng.uniform(low, high, size=(len(hourly_index), n_dg))
    return pd.DataFrame(gains, index=hourly_index, columns=[f"g_{i}" for i in range(1, n_dg + 1)])


def rescale_load(series: pd.Series, unit: str, rescale: Sequence[float] | None) -> pd.Series:
    """Load in per unit of the rated total load.

    Parameters
    ----------
    series : pandas.Series
        Load over the period, in ``unit``.
    unit : str
        Its unit (pu, W, kW, MW).
    rescale : (float, float) or None
        ``(min_pu, max_pu)``: map linearly so that the series' minimum becomes ``min_pu``
        and its maximum ``max_pu`` (the paper: 0.85 and 1.5); this is how a measured load
        of any size, in any unit, becomes the microgrid's load. Data whose minimum and
        maximum already are ``min_pu`` and ``max_pu`` is returned unchanged. ``None``
        keeps the values, which must then already be in pu.

    Returns
    -------
    pandas.Series
        Load [pu], named ``load_pu``.
    """
    if rescale is None:
        if LOAD_UNITS.get(unit) != "pu":
            raise ValueError(
                f"load is in {unit!r}; give load_rescale = (min_pu, max_pu) to map it to pu"
            )
        return series.astype(float).rename("load_pu")
    min_pu, max_pu = (float(value) for value in rescale)
    if not min_pu < max_pu:
        raise ValueError(f"load_rescale {rescale} must have min_pu < max_pu")
    low, high = float(series.min()), float(series.max())
    if not high > low:
        raise ValueError("load is constant; a linear map to [min_pu, max_pu] is undefined")
    if low == min_pu and high == max_pu:
        # Exact idempotence: the affine map would change the last bits of every value.
        return series.astype(float).rename("load_pu")
    mapped = min_pu + (series.astype(float) - low) * ((max_pu - min_pu) / (high - low))
    return mapped.rename("load_pu")


def build_profiles(
    *,
    irradiance_path: str | Path,
    irradiance_format: str,
    load_path: str | Path,
    load_format: str,
    irradiance_timezone: str | None,
    load_timezone: str | None,
    period_start: pd.Timestamp | str,
    period_end: pd.Timestamp | str,
    step_minutes: int,
    max_gap_hours: int,
    n_dg: int,
    gain_low: float,
    gain_high: float,
    seed: int,
    load_rescale: Sequence[float] | None,
    c1: float,
    c2: float,
    n_panels: int,
) -> tuple[pd.DataFrame, list[str]]:
    """The OPF's input profiles at ``step_minutes`` resolution.

    Parameters
    ----------
    irradiance_path, load_path : str or pathlib.Path
        Raw hourly files.
    irradiance_format, load_format : {"plain", "pvgis", "entsoe"}
        Their formats.
    irradiance_timezone, load_timezone : str or None
        IANA zone of each file's naive timestamps (plain files); None when they carry offsets.
    period_start, period_end : pandas.Timestamp or str
        Tz-aware period of the steps, ``period_end`` exclusive.
    step_minutes : int
        Resolution [min].
    max_gap_hours : int
        Longest gap filled by interpolation [h].
    n_dg : int
        Number of DGs.
    gain_low, gain_high : float
        Range of the irradiance gains [-].
    seed : int
        Seed of the gains.
    load_rescale : (float, float) or None
        See :func:`rescale_load`.
    c1 : float
        Panel model slope [W per W/m2].
    c2 : float
        Panel model intercept [W].
    n_panels : int
        Panels per DG [-].

    Returns
    -------
    profiles : pandas.DataFrame
        Columns ``time`` (UTC), ``irr_1`` .. ``irr_<n>`` [W/m2], ``P_pv_1`` .. ``P_pv_<n>``
        [kW] and ``load_pu`` [-], one row per step.
    repairs : list of str
        The gap repairs made, one message each.
    """
    common = {
        "period_start": period_start,
        "period_end": period_end,
        "max_gap_hours": max_gap_hours,
    }
    irr_raw, irr_unit = read_profile(irradiance_path, irradiance_format, irradiance_timezone)
    irradiance, irr_repairs = validate_hourly(
        irr_raw,
        irr_unit,
        name="irradiance",
        path=irradiance_path,
        quantity="irradiance",
        **common,
    )
    load_raw, load_unit = read_profile(load_path, load_format, load_timezone)
    load, load_repairs = validate_hourly(
        load_raw, load_unit, name="load", path=load_path, quantity="load", **common
    )
    load_pu = rescale_load(load, load_unit, load_rescale)

    gains = draw_irradiance_gains(irradiance.index, n_dg, gain_low, gain_high, seed)
    columns: dict[str, pd.Series] = {}
    for i in range(1, n_dg + 1):
        columns[f"irr_{i}"] = to_resolution(
            irradiance * gains[f"g_{i}"], period_start, period_end, step_minutes
        )
    for i in range(1, n_dg + 1):
        columns[f"P_pv_{i}"] = array_power_kw(columns[f"irr_{i}"], c1, c2, n_panels)
    columns["load_pu"] = to_resolution(load_pu, period_start, period_end, step_minutes)

    profiles = pd.DataFrame(columns)
    profiles.index.name = "time"
    return profiles.reset_index(), irr_repairs + load_repairs


def write_profiles(profiles: pd.DataFrame, path: str | Path) -> Path:
    """Write the profiles to parquet atomically and byte-for-byte reproducibly.

    The frame goes to a temporary file in the target's directory, then replaces the target
    with :func:`os.replace`, so a reader never sees half a file and a crash leaves no
    target behind for Snakemake to trust.

    Parameters
    ----------
    profiles : pandas.DataFrame
        The frame of :func:`build_profiles`.
    path : str or pathlib.Path
        The parquet file.

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(handle)
    try:
        # No index and a fixed codec: the bytes then depend only on the data and the
        # pyarrow version (which the file's metadata records).
        profiles.to_parquet(temporary, engine="pyarrow", index=False, compression="snappy")
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    return path
