"""From raw hourly files to the 5-minute irradiance, PV power and load profiles of the OPF.

The steps, as :func:`build_profiles` chains them:

1. read each file (:mod:`nnems.data.readers`);
2. validate it over the period and repair short gaps (:func:`validate_hourly`);
3. check that each raw series is plausible for its quantity and unit
   (:func:`check_plausibility`), before any rescaling can hide a wrong value;
4. bring the load to per unit of the rated load (:func:`rescale_load`);
5. draw one irradiance gain per DG and hourly sample (:func:`draw_irradiance_gains`),
   before the interpolation, as docs/model/pv.md's default says;
6. interpolate linearly to the OPF's resolution (:func:`to_resolution`);
7. PV power per DG from the paper's linear panel model (:func:`nnems.data.pv.panel_power`).
"""

from __future__ import annotations

import logging
import os
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from nnems.data.pv import array_power_kw
from nnems.data.readers import InputDataError, read_profile

logger = logging.getLogger(__name__)

__all__ = [
    "ImplausibleInputError",
    "PlausibilitySettings",
    "ProfileReport",
    "build_profiles",
    "check_plausibility",
    "draw_irradiance_gains",
    "rescale_load",
    "to_resolution",
    "validate_hourly",
    "write_profiles",
]

IRRADIANCE_MAX = 1400.0  # [W/m2] above any terrestrial hourly GHI; larger is a file error
IRRADIANCE_UNITS = {"W/m2": "W/m2", "W/m^2": "W/m2", "W/m²": "W/m2", "W m-2": "W/m2"}
LOAD_UNITS = {"pu": "pu", "p.u.": "pu", "W": "W", "kW": "kW", "MW": "MW"}
QUANTITIES = ("irradiance", "load")
_HOUR = pd.Timedelta(hours=1)
# MAD x 1.4826 estimates the standard deviation of normal data; mean absolute deviation x
# 1.2533 does the same, the fallback when more than half the values are equal (MAD = 0),
# as in Iglewicz & Hoaglin's modified z-score (1993).
_MAD_TO_SIGMA = 1.4826
_MEAN_AD_TO_SIGMA = 1.2533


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

    Checks, each raising :class:`nnems.data.readers.InputDataError` with file, name and time:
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


class ImplausibleInputError(InputDataError):
    """A raw series that parses but does not fit its quantity and unit.

    Raised by :func:`check_plausibility`; the message names the file and, per finding, the
    time and the value, and the config key that accepts the series on purpose.
    """


@dataclass(frozen=True)
class PlausibilitySettings:
    """Thresholds of :func:`check_plausibility`; ``from_config`` reads ``profiles.plausibility``.

    Attributes
    ----------
    max_robust_deviations : mapping of str to float
        Per quantity (``"irradiance"``, ``"load"``), the largest distance of a value from
        the series' robust centre [-], in robust deviations (1.4826 MAD, the standard
        deviation were the data normal). Irradiance gets more room: its daily peaks mix
        overcast and clear days (see :func:`check_plausibility`).
    irradiance_min_peak_w_m2 : float
        An irradiance series whose highest hour stays below this [W/m2] is taken for
        kW/m2 values under a W/m2 header.
    load_pu_median_range : (float, float)
        Range the median of a load in p.u. must lie in [pu].
    accept : tuple of str
        Quantities (``"irradiance"``, ``"load"``) whose findings are accepted on purpose:
        logged as warnings and returned instead of raised.
    """

    max_robust_deviations: Mapping[str, float] = field(
        default_factory=lambda: {"irradiance": 15.0, "load": 10.0}
    )
    irradiance_min_peak_w_m2: float = 10.0
    load_pu_median_range: tuple[float, float] = (0.05, 5.0)
    accept: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        key = "profiles.plausibility"
        limits = self.max_robust_deviations
        if sorted(limits) != sorted(QUANTITIES) or not all(v > 0.0 for v in limits.values()):
            raise ValueError(
                f"{key}.max_robust_deviations must give a number > 0 for each of "
                f"{list(QUANTITIES)}, got {dict(limits)}"
            )
        low, high = self.load_pu_median_range
        if not 0.0 < low < high:
            raise ValueError(
                f"{key}.load_pu_median_range must be [low, high] with 0 < low < high, "
                f"got {list(self.load_pu_median_range)}"
            )
        unknown = sorted(set(self.accept) - set(QUANTITIES))
        if unknown:
            raise ValueError(f"{key}.accept: {unknown} are not among {list(QUANTITIES)}")

    @classmethod
    def from_config(cls, plausibility: Mapping[str, Any]) -> PlausibilitySettings:
        """Settings from the config section ``profiles.plausibility``."""
        low, high = plausibility["load_pu_median_range"]
        return cls(
            max_robust_deviations={
                quantity: float(limit)
                for quantity, limit in plausibility["max_robust_deviations"].items()
            },
            irradiance_min_peak_w_m2=float(plausibility["irradiance_min_peak_w_m2"]),
            load_pu_median_range=(float(low), float(high)),
            accept=tuple(plausibility["accept"]),
        )


@dataclass(frozen=True)
class ProfileReport:
    """What :func:`build_profiles` repaired and what it accepted despite findings.

    Attributes
    ----------
    repairs : list of str
        One message per repair: a file read as cp1252 or UTF-16, a row a reader dropped
        (see :mod:`nnems.data.readers`), a short gap filled (:func:`validate_hourly`).
    accepted : list of str
        One message per plausibility finding accepted by ``profiles.plausibility.accept``
        (:func:`check_plausibility`).
    """

    repairs: list[str] = field(default_factory=list)
    accepted: list[str] = field(default_factory=list)


def _robust_centre_and_scale(reference: np.ndarray) -> tuple[float, float]:
    """Median and robust deviation (1.4826 MAD; 1.2533 mean absolute deviation if MAD = 0)."""
    centre = float(np.median(reference))
    spread = np.abs(reference - centre)
    scale = _MAD_TO_SIGMA * float(np.median(spread))
    if scale == 0.0:
        scale = _MEAN_AD_TO_SIGMA * float(np.mean(spread))
    return centre, scale


def _robust_deviations(values: np.ndarray, centre: float, scale: float) -> np.ndarray:
    """Signed distance from ``centre`` in units of ``scale``; +-inf off a zero-spread centre."""
    excess = values - centre
    if scale == 0.0:
        return np.where(excess == 0.0, 0.0, np.copysign(np.inf, excess))
    return excess / scale


def _daily_peaks(values: pd.Series) -> pd.Series:
    """Highest irradiance of each day that has sun; days split at the data's darkest hour.

    The split is at the hour of day (UTC) with the lowest mean, the site's own night, so
    that no day's peak is cut in two by the UTC date change, wherever the site is.
    """
    darkest_hour = int(values.groupby(values.index.hour).mean().idxmin())
    days = (values.index - pd.Timedelta(hours=darkest_hour)).floor("D")
    peaks = values.groupby(days).max()
    return peaks[peaks > 0.0]


def _constant_finding(values: pd.Series, name: str, unit: str) -> str | None:
    if values.nunique() > 1:
        return None
    span = f"from {_when(values.index[0])} to {_when(values.index[-1])}"
    why = (
        "no sunlight in the period: an empty column, or polar night?"
        if name == "irradiance" and values.iloc[0] == 0.0
        else "a placeholder rather than a measured profile?"
    )
    return f"{name} is {values.iloc[0]:g} {unit} at every hour {span} ({len(values)} values; {why})"


def _level_finding(
    values: pd.Series, name: str, unit: str, quantity: str, settings: PlausibilitySettings
) -> str | None:
    peak_time = values.idxmax()
    peak = f"largest value {values[peak_time]:g} at {_when(peak_time)}"
    if quantity == "irradiance":
        if values.max() < settings.irradiance_min_peak_w_m2:
            return (
                f"{name} never reaches {settings.irradiance_min_peak_w_m2:g} W/m2 in the period "
                f"({peak}): values in kW/m2 under a {unit} header? "
                "(limit profiles.plausibility.irradiance_min_peak_w_m2)"
            )
        return None
    if LOAD_UNITS.get(unit) != "pu":
        return None  # W, kW and MW are mapped by their own minimum and maximum
    median = float(values.median())
    low, high = settings.load_pu_median_range
    if low <= median <= high:
        return None
    return (
        f"{name} median {median:g} {unit} is outside [{low:g}, {high:g}] pu ({peak}): values "
        f"in W, kW or MW under a {unit} header? (limit profiles.plausibility.load_pu_median_range)"
    )


def _outlier_finding(
    values: pd.Series, name: str, unit: str, quantity: str, settings: PlausibilitySettings
) -> str | None:
    if quantity == "irradiance":
        reference = _daily_peaks(values).to_numpy(float)
        if len(reference) == 0:
            return None
        centre, scale = _robust_centre_and_scale(reference)
        # Only the upper side: dawn, dusk, overcast and night are all below the peaks.
        deviations = _robust_deviations(values.to_numpy(float), centre, scale)
        centre_label = "median daily peak"
    else:
        centre, scale = _robust_centre_and_scale(values.to_numpy(float))
        deviations = np.abs(_robust_deviations(values.to_numpy(float), centre, scale))
        centre_label = "median"
    limit = settings.max_robust_deviations[quantity]
    beyond = deviations > limit
    if not beyond.any():
        return None
    worst = int(np.argmax(deviations))
    time = values.index[worst]
    return (
        f"{name} {values.iloc[worst]:g} at {_when(time)} is {deviations[worst]:.0f} robust "
        f"deviations from the {centre_label} {centre:.3g} {unit} (1 robust deviation = "
        f"1.4826 MAD = {scale:.3g} {unit}; {int(beyond.sum())} value(s) beyond "
        f"profiles.plausibility.max_robust_deviations.{quantity} = {limit:g})"
    )


def check_plausibility(
    series: pd.Series,
    unit: str,
    *,
    name: str,
    path: str | Path,
    quantity: str,
    settings: PlausibilitySettings,
) -> list[str]:
    """Refuse a raw series that parses but does not look like its quantity in its unit.

    Run on the series over the period as :func:`validate_hourly` returns it, before any
    rescaling: :func:`rescale_load` maps the period's minimum and maximum to the p.u.
    range, so a single mistyped hour (``890.864`` for ``0.890864``) would otherwise squash
    the whole month to the bottom of the range without a word. The checks:

    1. **Constant series.** Every value equal: an all-zero irradiance (an empty column, or
       polar night) or a constant load (a placeholder; nor can ``rescale_pu`` map it). The
       other checks need a spread and are skipped.
    2. **Level that does not fit the unit.** Irradiance [W/m2] whose highest hour stays
       below ``irradiance_min_peak_w_m2``: any month with sun reaches hundreds of W/m2,
       the same data in kW/m2 stays below 1.4. A load in p.u. whose median is outside
       ``load_pu_median_range``: a p.u. load sits near 1, W, kW or MW data under a pu
       header do not. Loads in W, kW or MW are not checked for level: the rated load of
       the network is not known here, and ``rescale_pu`` maps them by their own range.
    3. **Robust outlier.** A value's robust deviation is its distance from a robust centre
       in units of 1.4826 MAD (the standard deviation, were the data normal; 1.2533 times
       the mean absolute deviation when more than half the values are equal and the MAD
       is 0). Flagged above ``max_robust_deviations[quantity]``.

       - *Load*: median and MAD of all the period's hours, both sides: a value ten times
         too small squashes the rescaled month as surely as one ten times too large. The
         shipped load reaches 2.3 deviations.
       - *Irradiance*: median and MAD of the **daily peaks**, upper side only. Half the
         hours are night zeros, so the median and MAD of all hours are small and every
         sunny noon would be "many deviations" away (with nights longer than days the MAD
         is 0 and every daylight hour would be); the non-zero hours alone mix dawn with
         noon. A clear noon is itself a daily peak, so it is measured against the spread
         of what the period's days reach (at most 2.9 deviations on the shipped May data),
         and only an hour far beyond every kind of day stands out. Low values are normal
         (dawn, dusk, overcast), hence one side. Days are split at the data's darkest
         hour of day (see :func:`_daily_peaks`).

       Limits of the irradiance test, by design: without the site's position there is no
       clear-sky envelope, so a mistyped hour that stays within what a clear day reaches
       cannot be told from one (89 typed as 890 at noon), and in a bright month the
       threshold lies above the physical bound of 1400 W/m2 that :func:`validate_hourly`
       enforces, which then decides. The test bites in dim months, where that bound is
       loose: with daily peaks of 60..140 W/m2 an hour of 900 W/m2 is 18 deviations out.
       Its default of 15 leaves room for a month of overcast days with a few clear ones
       (peaks spread from 60 to 450 W/m2 and clear noons of 900 W/m2 stay below about 14).

    Parameters
    ----------
    series : pandas.Series
        Hourly values over the period [unit], without NaN (as validated).
    unit : str
        The unit the file states.
    name : str
        Label of the profile in messages (e.g. ``"load"``).
    path : str or pathlib.Path
        The file the series came from, for messages.
    quantity : {"irradiance", "load"}
        Selects the checks.
    settings : PlausibilitySettings
        Thresholds, and the quantities accepted despite findings.

    Returns
    -------
    list of str
        The findings accepted because ``quantity`` is in ``settings.accept``, one message
        each (also logged as warnings); empty when nothing was found.

    Raises
    ------
    ImplausibleInputError
        A finding on a quantity not accepted; the message names the file, the time and
        the value of each finding and the key ``profiles.plausibility.accept``.
    """
    if quantity not in QUANTITIES:
        raise ValueError(f"quantity must be one of {QUANTITIES}, got {quantity!r}")
    values = series.dropna().astype(float)
    if values.empty:
        return []
    constant = _constant_finding(values, name, unit)
    if constant is not None:
        findings = [constant]
    else:
        candidates = (
            _level_finding(values, name, unit, quantity, settings),
            _outlier_finding(values, name, unit, quantity, settings),
        )
        findings = [finding for finding in candidates if finding is not None]
    if not findings:
        return []
    if quantity in settings.accept:
        accepted = [
            f"{path}: accepted by profiles.plausibility.accept: {finding}" for finding in findings
        ]
        for message in accepted:
            logger.warning(message)
        return accepted
    raise ImplausibleInputError(
        f"{path}: {'; '.join(findings)}; if the data is right, add {quantity!r} to "
        "profiles.plausibility.accept to accept it"
    )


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
    the DGs; it does not say how often. Default (docs/model/pv.md): per DG and per hourly sample,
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
    plausibility: PlausibilitySettings | None = None,
) -> tuple[pd.DataFrame, ProfileReport]:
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
    plausibility : PlausibilitySettings, optional
        Thresholds and accepted quantities of :func:`check_plausibility`; None uses the
        defaults, which equal config.yaml's ``profiles.plausibility``.

    Returns
    -------
    profiles : pandas.DataFrame
        Columns ``time`` (UTC), ``irr_1`` .. ``irr_<n>`` [W/m2], ``P_pv_1`` .. ``P_pv_<n>``
        [kW] and ``load_pu`` [-], one row per step.
    report : ProfileReport
        The repairs made (the readers' and the gap fills) and the plausibility findings
        accepted on purpose, one message each.

    Raises
    ------
    nnems.data.readers.InputDataError
        A file that cannot be read or validated, a load ``rescale_pu`` cannot map (e.g. a
        constant load), or (:class:`ImplausibleInputError`) an implausible series.
    """
    settings = plausibility if plausibility is not None else PlausibilitySettings()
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
    irr_accepted = check_plausibility(
        irradiance,
        irr_unit,
        name="irradiance",
        path=irradiance_path,
        quantity="irradiance",
        settings=settings,
    )
    load_raw, load_unit = read_profile(load_path, load_format, load_timezone)
    load, load_repairs = validate_hourly(
        load_raw, load_unit, name="load", path=load_path, quantity="load", **common
    )
    load_accepted = check_plausibility(
        load, load_unit, name="load", path=load_path, quantity="load", settings=settings
    )
    try:
        load_pu = rescale_load(load, load_unit, load_rescale)
    except ValueError as exc:
        raise InputDataError(
            f"{load_path}: {exc} (profiles.load.rescale_pu = {load_rescale}; null keeps a "
            "load that is already in p.u.)"
        ) from exc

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
    report = ProfileReport(
        repairs=[
            *irr_raw.attrs.get("repairs", []),
            *irr_repairs,
            *load_raw.attrs.get("repairs", []),
            *load_repairs,
        ],
        accepted=irr_accepted + load_accepted,
    )
    return profiles.reset_index(), report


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
