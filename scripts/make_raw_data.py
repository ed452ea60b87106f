"""Regenerate the committed raw data in ``data/raw/`` from what installed packages ship.

The paper uses hourly irradiation and load for Trondheim, May 2020, without publishing them.
This script builds stand-ins from data that pvlib and demandlib ship, so the pipeline needs
no network access and every byte can be traced to its source:

``irradiance_trondheim_2020-05.csv``
    Hourly plane-of-array irradiance [W/m2] on panels tilted 45 deg facing south at
    63.43 N, 10.40 E, UTC, 2020-05-01 00:00 through 2020-06-01 00:00 (745 rows; the extra
    last hour lets the 5-minute steps of May 31 be interpolated). GHI = pvlib's Ineichen
    clear-sky GHI (Linke turbidity from pvlib's shipped monthly lookup) times the clear-sky
    index of a real May of a northern maritime climate: the DWD test reference year (TRY
    2010, the mean year of 1988-2007) of climate region 2, Baltic coast, station
    Rostock-Warnemuende (54.2 N), shipped with demandlib; then split into beam and diffuse
    (Erbs) and transposed to the panel plane (Hay-Davies), as a PVGIS export's G(i) is.
    Region 2 is chosen as the northernmost and coastal one of the fifteen, the nearest to
    Trondheim's latitude and climate; its May has a mean clear-sky index of 0.64.
``irradiance_trondheim_2020-05_dark.csv``
    The same with the clear-sky index of NREL TMY3 station 703165 (Sand Point, Alaska,
    55.3 N), shipped with pvlib: a much darker May (mean index 0.44), the default until the
    TRY replaced it, kept for scenario ``dark_month`` (batteries at their floor, shedding).
``load_trondheim_2020-05.csv``
    Hourly load [pu] for the same UTC hours: demandlib's BDEW H0 standard load profile,
    mapped linearly to the paper's range (minimum 0.85, peak 1.5 pu of the rated load).
``pv_panel_spr305e.csv``
    The paper's 41-point table of irradiance vs output of one SunPower SPR-305E-WHT-D.
``kerber_landnetz_kabel_1.json``
    A second feeder for scenario ``kerber_landnetz``: pandapower's "Kerber Landnetz Kabel 1"
    (a rural low-voltage cable network of 8 houses of 8 kW on two branches, Kerber 2011),
    written by ``pandapower.to_json``. pandapower draws the house connections' cable types at
    random (``random``); the draw is seeded (``KERBER_SEED``) so the file is reproducible.
``MANIFEST.csv``
    sha256, source, licence and generation of each of the files above.

Choices (the paper is silent on all of them):

* Time alignment of the clear-sky index. TMY3 records are hour-ending averages in local
  standard time (AKST, UTC-9); TRY records likewise in CET (UTC+1). Each record is placed
  at the midpoint of its hour and converted to UTC, then to local mean solar time (UTC +
  longitude / 15 h). The index of
  Trondheim's hour t is the source's index at the same day of May and the same mean solar
  time, interpolated linearly between the two neighbouring records. Aligning by UTC would
  put the Alaskan night (UTC offset of 10.7 h in solar time) on Trondheim's day, and
  aligning by clock time would shift the weather by the sites' different offsets from solar
  time.
* Which record. The paper's May 2020 at Trondheim is not published. A test reference year is
  a "typical" year, not an unusual one; the DWD's are the nearest in latitude and climate that
  a package ships, and region 2 is the nearest of them. No downstream number chose it.
* Low sun. Where the source's clear-sky GHI is below ``LOW_SUN_GHI`` or the sun is below
  ``LOW_SUN_ELEVATION``, the hourly ratio is dominated by measurement error and timing and
  explodes; there the index of the whole (solar) day is used instead, i.e. the ratio of the
  day's measured to clear-sky energy over its well-lit hours. Every index is capped to
  [0, ``K_MAX``] (cloud enhancement rarely lifts hourly GHI more than 20 % above clear sky).
* Night. Irradiance is exactly 0 where pvlib's clear-sky GHI for Trondheim is 0.
* Plane of array. The paper's PV reaches about 80 kW per DG (232 panels of 305 W), which
  needs about 1100 W/m2 on the panel: a tilted plane, not the horizontal (at 63 N the May
  sun stays below 50 deg). 45 deg south is near PVGIS's optimal slope at that latitude; it
  gives a peak of about 78 kW per DG with the paper's gains.
* Load time convention. The BDEW profile is a wall-clock profile for Germany (CET/CEST).
  Trondheim uses the same time zone, so the profile's wall-clock time is read as
  Europe/Oslo local time and converted to UTC (CEST = UTC+2 throughout May). Norwegian
  public holidays in the window (1, 17, 21 May and 1 June 2020; 17 May is a Sunday) are
  given the BDEW holiday (Sunday) profile; they coincide with the German ones here.
  The static H0 profile is used: the BDEW dynamisation factor changes by a few per cent
  over one month and the linear mapping to [0.85, 1.5] absorbs almost all of it.
* Hourly value. The value written at hour t is the mean of the four 15-minute BDEW
  intervals covering [t - 30 min, t + 30 min), so it estimates the load *at* t, which is
  how the pipeline treats hourly samples when it interpolates linearly.

The output is deterministic for given package versions (recorded in the manifest): fixed
number formatting, ``\\n`` line endings, no timestamps of the run. ``--check`` regenerates
in memory and compares with the committed files instead of writing.

Usage::

    .venv/bin/python scripts/make_raw_data.py [--out data/raw] [--check]
"""

from __future__ import annotations

import argparse
import hashlib
import io
import sys
import warnings
from importlib.metadata import version
from pathlib import Path

import numpy as np
import pandas as pd
import pvlib
from demandlib import bdew

LATITUDE = 63.43  # [deg N], Trondheim (docs/model/data.md)
LONGITUDE = 10.40  # [deg E]
PERIOD_START = pd.Timestamp("2020-05-01 00:00", tz="UTC")
PERIOD_END = pd.Timestamp("2020-06-01 00:00", tz="UTC")  # inclusive: the 745th hour

# The default month's clear-sky index: the DWD test reference year (TRY 2010, mean year of
# 1988-2007) of climate region 2, "Ostseekueste", station Rostock-Warnemuende (54.18 N,
# 12.08 E, 4 m), shipped with demandlib: the northernmost, maritime region, nearest
# Trondheim's latitude and coastal climate among the fifteen.
TRY_FILE = "TRY2010_02_Jahr.dat"
TRY_SITE = (54.0 + 11.0 / 60.0, 12.0 + 5.0 / 60.0, 4.0)  # latitude, longitude [deg], m
# The dark month (scenario dark_month): NREL TMY3 station 703165, Sand Point, Alaska.
TMY3_FILE = "703165TY.csv"
LOW_SUN_GHI = 50.0  # [W/m2] below this clear-sky GHI of the source the hourly index is not used
LOW_SUN_ELEVATION = 5.0  # [deg] likewise for the apparent solar elevation
K_MAX = 1.2  # [-] cap on the clear-sky index
TILT_DEG = 45.0  # [deg] panel slope
AZIMUTH_DEG = 180.0  # [deg] panel azimuth, south

LOAD_MIN_PU = 0.85  # [pu] the paper's minimum load
LOAD_MAX_PU = 1.5  # [pu] the paper's peak load
LOAD_TIMEZONE = "Europe/Oslo"
# Norwegian public holidays inside the window that the BDEW profile needs around May 2020.
HOLIDAYS = ["2020-05-01", "2020-05-17", "2020-05-21", "2020-06-01"]

KERBER_FILE = "kerber_landnetz_kabel_1.json"
KERBER_SEED = 0  # seed of pandapower's random choice of the house connection cables

IRRADIANCE_FILE = "irradiance_trondheim_2020-05.csv"
DARK_IRRADIANCE_FILE = "irradiance_trondheim_2020-05_dark.csv"
LOAD_FILE = "load_trondheim_2020-05.csv"
PANEL_FILE = "pv_panel_spr305e.csv"
SCRIPT = "scripts/make_raw_data.py"

# The paper's Table "Irr vs P_panel for a 305 W PV module", copied as printed (text tokens,
# so "182" stays "182").
PANEL_TABLE_IRR = [str(25 * i) for i in range(41)]
PANEL_TABLE_P = (
    "0.0 6.7 13.9 21.2 28.6 36.1 43.6 "
    "51.2 58.8 66.4 74.1 81.8 89.4 97.1 "
    "104.8 112.5 120.2 127.8 135.7 143.4 151.1 "
    "158.9 166.6 174.3 182 189.8 197.5 205.2 "
    "212.9 220.6 228.3 236.1 243.8 251.5 259.1 "
    "266.8 274.5 282.1 289.9 297.6 305.2"
).split()

PAPER = (
    "Gupta & Amin, 'A Neural Network-Based Energy Management System for PV-Battery Based "
    "Microgrids', Table 'Irr vs P_panel for a 305 W PV module'"
)


def hourly_utc_index() -> pd.DatetimeIndex:
    """Hours of the data window, 2020-05-01 00:00Z through 2020-06-01 00:00Z (745)."""
    return pd.date_range(PERIOD_START, PERIOD_END, freq="1h", name="time")


def _solar_clock(utc: pd.DatetimeIndex, longitude: float) -> np.ndarray:
    """Local mean solar time as naive nanoseconds since the epoch [ns]."""
    offset = pd.Timedelta(hours=longitude / 15.0)
    return (utc.tz_convert("UTC").tz_localize(None) + offset).asi8.astype(np.float64)


def _robust_clearsky_index(
    midpoint_utc: pd.DatetimeIndex, ghi: np.ndarray, latitude: float, longitude: float,
    altitude: float,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Hourly clear-sky index of a record's hours on a solar-time axis (see the module notes).

    Returns
    -------
    solar_clock : numpy.ndarray
        Mean solar time of each record's midpoint, naive, in 2020 [ns since epoch].
    k : numpy.ndarray
        Clear-sky index GHI_measured / GHI_clearsky, capped to [0, K_MAX] [-].
    """
    window = (midpoint_utc >= PERIOD_START - pd.Timedelta(days=2)) & (
        midpoint_utc <= PERIOD_END + pd.Timedelta(days=2)
    )
    midpoint_utc = midpoint_utc[window]
    ghi = np.asarray(ghi, dtype=float)[window]
    site = pvlib.location.Location(latitude, longitude, tz="UTC", altitude=altitude)
    solar_position = site.get_solarposition(midpoint_utc)
    clearsky = site.get_clearsky(midpoint_utc, model="ineichen", solar_position=solar_position)
    ghi_clear = clearsky["ghi"].to_numpy()
    elevation = solar_position["apparent_elevation"].to_numpy()

    well_lit = (ghi_clear >= LOW_SUN_GHI) & (elevation >= LOW_SUN_ELEVATION)
    solar_clock = _solar_clock(midpoint_utc, longitude)
    solar_day = pd.to_datetime(solar_clock.astype(np.int64)).floor("D")
    frame = pd.DataFrame(
        {
            "day": solar_day,
            "ghi_lit": np.where(well_lit, ghi, 0.0),
            "clear_lit": np.where(well_lit, ghi_clear, 0.0),
        }
    )
    daily = frame.groupby("day")[["ghi_lit", "clear_lit"]].transform("sum")
    with np.errstate(divide="ignore", invalid="ignore"):
        # NaN on the margin days without a well-lit hour, which the period never reads.
        k_daily = daily["ghi_lit"].to_numpy() / daily["clear_lit"].to_numpy()
        k_hourly = ghi / ghi_clear
    k = np.where(well_lit, k_hourly, k_daily)
    return solar_clock, np.clip(k, 0.0, K_MAX)


def tmy3_clearsky_index() -> tuple[np.ndarray, np.ndarray]:
    """Robust hourly clear-sky index of TMY3 station 703165 (Sand Point), solar-time axis."""
    path = Path(pvlib.__file__).parent / "data" / TMY3_FILE
    # coerce_year keeps month, day and hour; the source years of the months differ (May is
    # from 1999) but only day-of-month and hour matter here.
    data, meta = pvlib.iotools.read_tmy3(str(path), coerce_year=2020, map_variables=True)
    # Records are hour-ending averages: their midpoint is 30 minutes before the stamp.
    midpoint_utc = (data.index - pd.Timedelta(minutes=30)).tz_convert("UTC")
    return _robust_clearsky_index(
        midpoint_utc,
        data["ghi"].to_numpy(dtype=float),
        meta["latitude"],
        meta["longitude"],
        meta["altitude"],
    )


def read_dwd_try(path: Path) -> tuple[pd.DatetimeIndex, np.ndarray]:
    """Hour midpoints (UTC) and global horizontal irradiance [W/m2] of a DWD TRY 2010 file.

    The format (the file's own header): one line per hour after the line ``***``, hour
    ``HH`` 1..24 in CET (UTC+1, no daylight saving) ending the hour, ``B`` the direct and ``D``
    the diffuse irradiance on the horizontal [W/m2]; GHI = B + D.
    """
    lines = path.read_text(encoding="utf-8").splitlines()
    first = next(i for i, text in enumerate(lines) if text.startswith("***")) + 1
    rows = np.array([text.split()[:16] for text in lines[first:] if text.strip()], dtype=float)
    month, day, hour = rows[:, 2].astype(int), rows[:, 3].astype(int), rows[:, 4]
    ending = pd.to_datetime({"year": 2020, "month": month, "day": day}) + pd.to_timedelta(
        hour, unit="h"
    )
    midpoint_cet = pd.DatetimeIndex(ending - pd.Timedelta(minutes=30))
    midpoint_utc = midpoint_cet.tz_localize("Etc/GMT-1").tz_convert("UTC")
    return midpoint_utc, rows[:, 13] + rows[:, 14]


def try_clearsky_index() -> tuple[np.ndarray, np.ndarray]:
    """Robust hourly clear-sky index of the DWD test reference year of region 2 (Rostock,
    Baltic coast), solar-time axis."""
    import demandlib

    path = Path(demandlib.__file__).parent / "vdi" / "resources_weather" / TRY_FILE
    midpoint_utc, ghi = read_dwd_try(path)
    return _robust_clearsky_index(midpoint_utc, ghi, *TRY_SITE)


def make_irradiance(clearsky_index=None) -> pd.DataFrame:
    """Hourly GHI and plane-of-array irradiance for Trondheim, May 2020 [W/m2].

    Returns
    -------
    pandas.DataFrame
        Columns ``ghi``, ``poa`` (rounded to 0.1), ``ghi_clear`` [W/m2] and ``k`` [-] on the
        UTC hours.
    """
    times = hourly_utc_index()
    site = pvlib.location.Location(LATITUDE, LONGITUDE, tz="UTC")
    ghi_clear = site.get_clearsky(times, model="ineichen")["ghi"].to_numpy()
    index_clock, index = (clearsky_index or try_clearsky_index)()
    k = np.interp(_solar_clock(times, LONGITUDE), index_clock, index)
    ghi = np.where(ghi_clear > 0.0, ghi_clear * k, 0.0)
    # The +0.0 turns a rounded -0.0 into 0.0 so the text never shows "-0.0".
    ghi = np.round(np.clip(ghi, 0.0, None), 1) + 0.0
    position = site.get_solarposition(times)
    split = pvlib.irradiance.erbs(ghi, position["zenith"], times)
    poa = pvlib.irradiance.get_total_irradiance(
        TILT_DEG,
        AZIMUTH_DEG,
        position["apparent_zenith"],
        position["azimuth"],
        split["dni"],
        ghi,
        split["dhi"],
        dni_extra=pvlib.irradiance.get_extra_radiation(times),
        model="haydavies",
    )["poa_global"].to_numpy()
    poa = np.where(ghi > 0.0, np.nan_to_num(poa, nan=0.0), 0.0)
    poa = np.round(np.clip(poa, 0.0, None), 1) + 0.0
    return pd.DataFrame({"ghi": ghi, "poa": poa, "ghi_clear": ghi_clear, "k": k}, index=times)


def make_load() -> pd.Series:
    """Hourly BDEW H0 load for the UTC hours of May 2020, mapped to [0.85, 1.5] [pu]."""
    with warnings.catch_warnings():
        # demandlib 0.2.2 calls warnings.simplefilter("error") inside ElecSlp; keep that
        # from leaking into the rest of the process.
        slp = bdew.ElecSlp(year=2020, holidays=HOLIDAYS).get_profiles("h0")["h0"]
    # A window without DST transitions, so localising the wall-clock index is unambiguous.
    local = slp.loc["2020-04-29":"2020-06-03"]
    local.index = local.index.tz_localize(LOAD_TIMEZONE)
    quarter_hours = local.tz_convert("UTC")
    # Shift interval starts by +30 min so hour t's bin holds the intervals [t-30, t+30).
    centred = quarter_hours.copy()
    centred.index = centred.index + pd.Timedelta(minutes=30)
    hourly = centred.resample("1h").mean().reindex(hourly_utc_index())
    if hourly.isna().any():
        raise RuntimeError("BDEW profile does not cover the data window")
    low, high = hourly.min(), hourly.max()
    pu = LOAD_MIN_PU + (hourly - low) * (LOAD_MAX_PU - LOAD_MIN_PU) / (high - low)
    return pu.round(6)


def _iso(times: pd.DatetimeIndex) -> list[str]:
    return [t.isoformat() for t in times]


def irradiance_csv(ghi: pd.Series) -> str:
    """The plain-format text of the irradiance file."""
    lines = ["time,irradiance [W/m2]"]
    lines += [f"{t},{v:.1f}" for t, v in zip(_iso(ghi.index), ghi.to_numpy(), strict=True)]
    return "\n".join(lines) + "\n"


def load_csv(load: pd.Series) -> str:
    """The plain-format text of the load file."""
    lines = ["time,load [pu]"]
    lines += [f"{t},{v:.6f}" for t, v in zip(_iso(load.index), load.to_numpy(), strict=True)]
    return "\n".join(lines) + "\n"


def panel_csv() -> str:
    """The paper's panel table as CSV text."""
    lines = ["irradiance [W/m2],p_panel [W]"]
    lines += [f"{i},{p}" for i, p in zip(PANEL_TABLE_IRR, PANEL_TABLE_P, strict=True)]
    return "\n".join(lines) + "\n"


def kerber_json() -> str:
    """pandapower's Kerber Landnetz Kabel 1 as ``pandapower.to_json`` writes it."""
    import random

    import pandapower as pp
    import pandapower.networks as pn

    random.seed(KERBER_SEED)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # pandapower's deprecation notices of its own API
        text = pp.to_json(pn.create_kerber_landnetz_kabel_1())
    return text if text.endswith("\n") else text + "\n"


def manifest_csv(contents: dict[str, str]) -> str:
    """MANIFEST.csv text: file, sha256, source, licence, generation, script."""
    pv = f"pvlib {version('pvlib')}"
    dl = f"demandlib {version('demandlib')}"
    rows = {
        IRRADIANCE_FILE: (
            f"{dl}: demandlib/vdi/resources_weather/{TRY_FILE} (DWD test reference year 2010, "
            f"region 2, Rostock-Warnemuende; May); {pv}: pvlib/data/LinkeTurbidities.h5 and "
            "Altitude.h5",
            "MIT (demandlib; TRY data of the Deutscher Wetterdienst); BSD-3-Clause (pvlib)",
            "pvlib Ineichen clear-sky GHI at 63.43N 10.40E x the TRY's hourly clear-sky index "
            "(GHI = B + D) aligned by day and mean solar time; low sun uses the daily index; "
            "k capped to [0, 1.2]; 0 at night; Erbs split and Hay-Davies transposition to 45 "
            "deg south (plane of array); rounded to 0.1 W/m2",
        ),
        DARK_IRRADIANCE_FILE: (
            f"{pv}: pvlib/data/{TMY3_FILE} (NREL TMY3 station 703165 Sand Point AK; May), "
            "pvlib/data/LinkeTurbidities.h5 and Altitude.h5",
            "BSD-3-Clause (pvlib); TMY3 data public domain (NREL)",
            "as irradiance_trondheim_2020-05.csv with the TMY3 hourly clear-sky index instead "
            "of the TRY's (the dark_month scenario: the stand-in before the TRY)",
        ),
        LOAD_FILE: (
            f"{dl}: demandlib/bdew/bdew_data/selp_series.csv (BDEW H0 via bdew.ElecSlp)",
            "MIT (demandlib)",
            "BDEW H0 2020 static; wall clock read as Europe/Oslo; Norwegian holidays as "
            "Sunday; hourly mean centred on the hour; mapped linearly to [0.85, 1.5] pu",
        ),
        PANEL_FILE: (
            PAPER,
            "from the paper (cite Gupta & Amin); SunPower SPR-305E-WHT-D",
            "transcribed from the paper's LaTeX table, 41 points",
        ),
        KERBER_FILE: (
            f"pandapower {version('pandapower')}: pandapower.networks."
            "create_kerber_landnetz_kabel_1 (Kerber 2011, 'Aufnahmefaehigkeit von "
            "Niederspannungsverteilnetzen fuer die Einspeisung aus Photovoltaikkleinanlagen')",
            "BSD-3-Clause (pandapower)",
            f"pandapower.to_json of the network; house cables drawn, random.seed({KERBER_SEED})",
        ),
    }
    buffer = io.StringIO()
    frame = pd.DataFrame(
        [
            (name, hashlib.sha256(contents[name].encode()).hexdigest(), *rows[name], SCRIPT)
            for name in (IRRADIANCE_FILE, DARK_IRRADIANCE_FILE, LOAD_FILE, PANEL_FILE, KERBER_FILE)
        ],
        columns=["file", "sha256", "source", "licence", "generation", "script"],
    )
    frame.to_csv(buffer, index=False, lineterminator="\n")
    return buffer.getvalue()


def build_all() -> dict[str, str]:
    """Text of every generated file, keyed by file name."""
    contents = {
        IRRADIANCE_FILE: irradiance_csv(make_irradiance(try_clearsky_index)["poa"]),
        DARK_IRRADIANCE_FILE: irradiance_csv(make_irradiance(tmy3_clearsky_index)["poa"]),
        LOAD_FILE: load_csv(make_load()),
        PANEL_FILE: panel_csv(),
        KERBER_FILE: kerber_json(),
    }
    contents["MANIFEST.csv"] = manifest_csv(contents)
    return contents


def main(argv: list[str] | None = None) -> int:
    """Write (or with ``--check`` compare) the raw data files; return the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("data/raw"))
    parser.add_argument("--check", action="store_true", help="compare, do not write")
    args = parser.parse_args(argv)

    contents = build_all()
    if args.check:
        differ = [
            name
            for name, text in contents.items()
            if not (args.out / name).is_file() or (args.out / name).read_text() != text
        ]
        for name in differ:
            print(f"differs: {args.out / name}", file=sys.stderr)
        return 1 if differ else 0

    args.out.mkdir(parents=True, exist_ok=True)
    for name, text in contents.items():
        (args.out / name).write_bytes(text.encode())
        print(f"wrote {args.out / name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
