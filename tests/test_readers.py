"""Tests of nnems.data.readers: each reader on a small realistic file, and each malformed case."""

from __future__ import annotations

import gzip
import logging
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from nnems.data.readers import (
    InputDataError,
    read_entsoe_load,
    read_plain_csv,
    read_profile,
    read_pvgis_hourly,
)


def write(tmp_path: Path, text: str, name: str = "profile.csv") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


PLAIN = (
    "time,irradiance [W/m2]\n"
    "2020-05-01T00:00:00+00:00,0.0\n"
    "2020-05-01T01:00:00+00:00,12.5\n"
    "2020-05-01T02:00:00+00:00,40.0\n"
)

# A PVGIS 5.2 seriescalc export (horizontal plane), shortened to three hours.
PVGIS = (
    "Latitude (decimal degrees):\t63.430\n"
    "Longitude (decimal degrees):\t10.400\n"
    "Elevation (m):\t50\n"
    "Radiation database:\tPVGIS-ERA5\n"
    "\n"
    "\n"
    "Slope: 0 deg. \n"
    "Azimuth: 0 deg. \n"
    "time,G(i),H_sun,T2m,WS10m,Int\n"
    "20200501:0010,0.0,0.0,2.91,3.17,0.0\n"
    "20200501:0110,0.0,1.5,2.70,3.10,0.0\n"
    "20200501:0210,35.2,5.1,2.60,3.03,0.0\n"
    "\n"
    "G(i): Global irradiance on the inclined plane (plane of the array) (W/m2)\n"
    "H_sun: Sun height (degree)\n"
    "T2m: 2-m air temperature (degree Celsius)\n"
    "WS10m: 10-m total wind speed (m/s)\n"
    "Int: 1 means solar radiation values are reconstructed\n"
    "\n"
    "PVGIS (c) European Union, 2001-2024\n"
)

ENTSOE_HEADER = (
    '"Time (CET/CEST)","Day-ahead Total Load Forecast [MW] - BZN|NO3",'
    '"Actual Total Load [MW] - BZN|NO3"\n'
)


def entsoe_row(start: str, end: str, forecast: str, actual: str) -> str:
    return f'"{start} - {end}","{forecast}","{actual}"\n'


# --- plain -------------------------------------------------------------------------------


def test_plain_reads_values_unit_and_utc_index(tmp_path: Path) -> None:
    series, unit = read_plain_csv(write(tmp_path, PLAIN))
    assert unit == "W/m2"
    assert series.index.name == "time"
    assert str(series.index.tz) == "UTC"
    assert series.tolist() == [0.0, 12.5, 40.0]
    assert series.index[1] == pd.Timestamp("2020-05-01T01:00Z")


def test_plain_unit_comes_from_the_header(tmp_path: Path) -> None:
    text = "time,load [kW]\n2020-05-01T00:00:00+00:00,30.5\n"
    assert read_plain_csv(write(tmp_path, text))[1] == "kW"


def test_plain_converts_offsets_to_utc(tmp_path: Path) -> None:
    text = "time,load [pu]\n2020-05-01T02:00:00+02:00,1.0\n"
    series, _ = read_plain_csv(write(tmp_path, text))
    assert series.index[0] == pd.Timestamp("2020-05-01T00:00Z")


def test_plain_empty_file_raises(tmp_path: Path) -> None:
    with pytest.raises(InputDataError, match="empty"):
        read_plain_csv(write(tmp_path, ""))


def test_plain_truncated_last_line_raises(tmp_path: Path) -> None:
    truncated = PLAIN[: PLAIN.rindex(",") + 2]  # "...,4" cut from "...,40.0\n"
    with pytest.raises(InputDataError, match="line 4: .*truncated"):
        read_plain_csv(write(tmp_path, truncated))


def test_plain_header_without_unit_raises(tmp_path: Path) -> None:
    with pytest.raises(InputDataError, match="line 1"):
        read_plain_csv(write(tmp_path, PLAIN.replace(" [W/m2]", "")))


def test_plain_wrong_number_of_columns_raises(tmp_path: Path) -> None:
    text = PLAIN.replace("01T01:00:00+00:00,12.5", "01T01:00:00+00:00,12.5,3")
    with pytest.raises(InputDataError, match="line 3: expected 2 fields"):
        read_plain_csv(write(tmp_path, text))


def test_plain_non_numeric_value_names_the_line(tmp_path: Path) -> None:
    with pytest.raises(InputDataError, match="line 3: value 'abc'"):
        read_plain_csv(write(tmp_path, PLAIN.replace("12.5", "abc")))


def test_plain_unparseable_timestamp_names_the_line(tmp_path: Path) -> None:
    text = PLAIN.replace("2020-05-01T02:00:00+00:00", "01.05.2020 02:00")
    with pytest.raises(InputDataError, match="line 4: timestamp"):
        read_plain_csv(write(tmp_path, text))


def test_plain_naive_timestamps_without_timezone_raise(tmp_path: Path) -> None:
    with pytest.raises(InputDataError, match="line 2: .*no UTC offset"):
        read_plain_csv(write(tmp_path, PLAIN.replace("+00:00", "")))


def test_plain_naive_timestamps_are_localised_with_timezone(tmp_path: Path) -> None:
    series, _ = read_plain_csv(write(tmp_path, PLAIN.replace("+00:00", "")), timezone="Europe/Oslo")
    # CEST is UTC+2 in May.
    assert series.index[0] == pd.Timestamp("2020-04-30T22:00Z")


def test_plain_nonexistent_local_hour_raises(tmp_path: Path) -> None:
    text = "time,load [pu]\n2020-03-29T01:00:00,1.0\n2020-03-29T02:00:00,1.0\n"
    with pytest.raises(InputDataError, match="line 3: .*does not exist"):
        read_plain_csv(write(tmp_path, text), timezone="Europe/Oslo")


def test_plain_ambiguous_local_hour_raises(tmp_path: Path) -> None:
    text = "time,load [pu]\n2020-10-25T01:00:00,1.0\n2020-10-25T02:00:00,1.0\n"
    with pytest.raises(InputDataError, match="line 3: .*exists twice"):
        read_plain_csv(write(tmp_path, text), timezone="Europe/Oslo")


def test_plain_empty_value_is_nan_not_dropped(tmp_path: Path) -> None:
    series, _ = read_plain_csv(write(tmp_path, PLAIN.replace("12.5", "")))
    assert len(series) == 3
    assert np.isnan(series.iloc[1])


@pytest.mark.parametrize("token", ["inf", "-inf", "Infinity", "1e999"])
def test_plain_infinite_value_names_file_line_and_value(tmp_path: Path, token: str) -> None:
    path = write(tmp_path, PLAIN.replace("12.5", token))
    with pytest.raises(InputDataError, match=f"{path}, line 3: value '{token}' is infinite"):
        read_plain_csv(path)


def test_pvgis_infinite_value_names_the_line(tmp_path: Path) -> None:
    with pytest.raises(InputDataError, match="line 12: value 'inf' is infinite"):
        read_pvgis_hourly(write(tmp_path, PVGIS.replace("35.2", "inf")))


# --- encodings ---------------------------------------------------------------------------

PLAIN_W_M2_SUPERSCRIPT = PLAIN.replace("[W/m2]", "[W/m²]")


def write_bytes(tmp_path: Path, data: bytes, name: str = "profile.csv") -> Path:
    path = tmp_path / name
    path.write_bytes(data)
    return path


def test_utf8_file_has_no_decoding_repair(tmp_path: Path) -> None:
    series, unit = read_plain_csv(write(tmp_path, PLAIN_W_M2_SUPERSCRIPT))
    assert unit == "W/m²"
    assert series.attrs["repairs"] == []


@pytest.mark.parametrize("encoding", ["latin-1", "cp1252"])
def test_latin1_and_cp1252_exports_are_read_as_cp1252_and_logged(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, encoding: str
) -> None:
    path = write_bytes(tmp_path, PLAIN_W_M2_SUPERSCRIPT.encode(encoding))
    with caplog.at_level(logging.WARNING, logger="nnems.data.readers"):
        series, unit = read_plain_csv(path)
    assert unit == "W/m²"
    assert series.tolist() == [0.0, 12.5, 40.0]
    (note,) = series.attrs["repairs"]
    assert (
        note == f"{path}: not UTF-8 (byte 0xb2 at line 1); read as cp1252 (Windows-1252 / Latin-1)"
    )
    assert note in caplog.text


@pytest.mark.parametrize("encoding", ["utf-16", "utf-16-be", "utf-32"])
def test_utf16_and_utf32_with_a_byte_order_mark_are_decoded(tmp_path: Path, encoding: str) -> None:
    data = PLAIN_W_M2_SUPERSCRIPT.encode(encoding)
    if encoding == "utf-16-be":
        data = b"\xfe\xff" + data  # Python writes the mark only for the generic codec
    series, unit = read_plain_csv(write_bytes(tmp_path, data))
    assert (series.tolist(), unit) == ([0.0, 12.5, 40.0], "W/m²")
    assert "read as UTF-" in series.attrs["repairs"][0]


def test_utf16_without_byte_order_mark_is_refused_with_the_conversion(tmp_path: Path) -> None:
    path = write_bytes(tmp_path, PLAIN.encode("utf-16-le"))
    with pytest.raises(InputDataError, match=f"{path}: looks like UTF-16LE .*iconv -f UTF-16LE"):
        read_plain_csv(path)


def test_gzip_file_is_refused_naming_the_magic_bytes(tmp_path: Path) -> None:
    path = write_bytes(tmp_path, gzip.compress(PLAIN.encode()), name="profile.csv.gz")
    with pytest.raises(InputDataError, match=f"{path}: not a text file: gzip.*1f 8b"):
        read_plain_csv(path)


def test_xlsx_workbook_is_refused_as_a_zip_archive(tmp_path: Path) -> None:
    path = write_bytes(tmp_path, b"PK\x03\x04\x14\x00\x06\x00" + bytes(range(256)))
    with pytest.raises(InputDataError, match=f"{path}: not a text file: a ZIP archive.*xlsx"):
        read_pvgis_hourly(path)


def test_binary_file_is_refused_naming_the_nul_byte(tmp_path: Path) -> None:
    path = write_bytes(tmp_path, PLAIN.encode() + b"\x00\x13\x37\xff\n")
    with pytest.raises(InputDataError, match=f"{path}, line 5: not a text file: NUL byte at byte"):
        read_entsoe_load(path)


def test_control_characters_are_not_read_as_cp1252_text(tmp_path: Path) -> None:
    path = write_bytes(tmp_path, PLAIN.encode() + b"\xb2\x02\x03\n")
    with pytest.raises(InputDataError, match=f"{path}, line 5: not a text file: control"):
        read_plain_csv(path)


def test_bytes_undefined_in_cp1252_are_refused_naming_the_line(tmp_path: Path) -> None:
    path = write_bytes(tmp_path, PLAIN.replace("12.5", "12\x815").encode("latin-1"))
    with pytest.raises(InputDataError, match=f"{path}, line 3: neither UTF-8 nor cp1252 .*0x81"):
        read_plain_csv(path)


# --- PVGIS -------------------------------------------------------------------------------


def test_pvgis_reads_global_irradiance_floored_to_the_hour(tmp_path: Path) -> None:
    series, unit = read_pvgis_hourly(write(tmp_path, PVGIS))
    assert unit == "W/m2"
    assert series.tolist() == [0.0, 0.0, 35.2]
    assert series.index[2] == pd.Timestamp("2020-05-01T02:00Z")
    assert series.attrs["sample_minute"] == [10]
    assert series.attrs["slope_deg"] == 0.0


def test_pvgis_sums_components_without_global_column(tmp_path: Path) -> None:
    text = PVGIS.replace("time,G(i),H_sun", "time,Gb(i),Gd(i),Gr(i),H_sun").replace(
        "20200501:0210,35.2,", "20200501:0210,20.0,15.0,0.2,"
    )
    text = text.replace(":0010,0.0,", ":0010,0.0,0.0,0.0,").replace(
        ":0110,0.0,", ":0110,0.0,0.0,0.0,"
    )
    series, _ = read_pvgis_hourly(write(tmp_path, text))
    assert series.iloc[2] == pytest.approx(35.2)


def test_pvgis_wrong_field_count_names_the_line(tmp_path: Path) -> None:
    text = PVGIS.replace("20200501:0110,0.0,1.5,2.70,3.10,0.0", "20200501:0110,0.0,1.5")
    with pytest.raises(InputDataError, match="line 11: expected 6 fields"):
        read_pvgis_hourly(write(tmp_path, text))


def test_pvgis_non_numeric_value_names_the_line(tmp_path: Path) -> None:
    with pytest.raises(InputDataError, match="line 12: value 'x'"):
        read_pvgis_hourly(write(tmp_path, PVGIS.replace("35.2", "x")))


def test_pvgis_bad_time_names_the_line(tmp_path: Path) -> None:
    with pytest.raises(InputDataError, match="line 10: time"):
        read_pvgis_hourly(write(tmp_path, PVGIS.replace("20200501:0010", "2020-05-01 00:10")))


def test_pvgis_without_header_raises(tmp_path: Path) -> None:
    with pytest.raises(InputDataError, match="no header"):
        read_pvgis_hourly(write(tmp_path, PVGIS.replace("time,G(i)", "tim,G(i)")))


# --- ENTSO-E -----------------------------------------------------------------------------


def test_entsoe_hourly_cest_to_utc_and_unit(tmp_path: Path) -> None:
    text = ENTSOE_HEADER + entsoe_row("01.05.2020 00:00", "01.05.2020 01:00", "2862", "2803")
    text += entsoe_row("01.05.2020 01:00", "01.05.2020 02:00", "2790", "2751")
    series, unit = read_entsoe_load(write(tmp_path, text))
    assert unit == "MW"
    assert series.index[0] == pd.Timestamp("2020-04-30T22:00Z")
    assert series.tolist() == [2803.0, 2751.0]


def test_entsoe_utc_column_is_not_shifted(tmp_path: Path) -> None:
    text = ENTSOE_HEADER.replace("Time (CET/CEST)", "Time (UTC)") + entsoe_row(
        "01.05.2020 00:00", "01.05.2020 01:00", "2862", "2803"
    )
    series, _ = read_entsoe_load(write(tmp_path, text))
    assert series.index[0] == pd.Timestamp("2020-05-01T00:00Z")


def test_entsoe_missing_values_become_nan(tmp_path: Path) -> None:
    text = ENTSOE_HEADER + entsoe_row("01.05.2020 00:00", "01.05.2020 01:00", "2862", "-")
    text += entsoe_row("01.05.2020 01:00", "01.05.2020 02:00", "2790", "N/A")
    text += entsoe_row("01.05.2020 02:00", "01.05.2020 03:00", "2790", "2700")
    series, _ = read_entsoe_load(write(tmp_path, text))
    assert len(series) == 3
    assert series.isna().tolist() == [True, True, False]


def test_entsoe_autumn_duplicate_hour_is_resolved_by_order(tmp_path: Path) -> None:
    text = ENTSOE_HEADER
    for start, end, value in [
        ("25.10.2020 01:00", "25.10.2020 02:00", "1"),
        ("25.10.2020 02:00", "25.10.2020 03:00", "2"),  # summer time, 00:00 UTC
        ("25.10.2020 02:00", "25.10.2020 03:00", "3"),  # winter time, 01:00 UTC
        ("25.10.2020 03:00", "25.10.2020 04:00", "4"),
    ]:
        text += entsoe_row(start, end, "0", value)
    series, _ = read_entsoe_load(write(tmp_path, text))
    expected = pd.date_range("2020-10-24T23:00Z", periods=4, freq="1h")
    assert series.index.equals(pd.DatetimeIndex(expected, name="time"))
    assert series.tolist() == [1.0, 2.0, 3.0, 4.0]


def test_entsoe_spring_gap_gives_consecutive_utc_hours(tmp_path: Path) -> None:
    text = ENTSOE_HEADER
    text += entsoe_row("29.03.2020 01:00", "29.03.2020 03:00", "0", "1")
    text += entsoe_row("29.03.2020 03:00", "29.03.2020 04:00", "0", "2")
    text += entsoe_row("29.03.2020 04:00", "29.03.2020 05:00", "0", "3")
    series, _ = read_entsoe_load(write(tmp_path, text))
    assert (np.diff(series.index.asi8) == 3600 * 10**9).all()


def test_entsoe_nonexistent_spring_hour_raises(tmp_path: Path) -> None:
    text = ENTSOE_HEADER
    text += entsoe_row("29.03.2020 01:00", "29.03.2020 02:00", "0", "1")
    text += entsoe_row("29.03.2020 02:00", "29.03.2020 03:00", "0", "2")
    text += entsoe_row("29.03.2020 03:00", "29.03.2020 04:00", "0", "3")
    with pytest.raises(InputDataError, match="line 3: .*does not exist"):
        read_entsoe_load(write(tmp_path, text))


@pytest.mark.parametrize("missing", ["N/A", "-", "", "n/e"])
def test_entsoe_listed_spring_hour_without_value_is_dropped_and_reported(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, missing: str
) -> None:
    text = ENTSOE_HEADER
    text += entsoe_row("29.03.2020 01:00", "29.03.2020 02:00", "0", "1")
    text += entsoe_row("29.03.2020 02:00", "29.03.2020 03:00", "0", missing)
    text += entsoe_row("29.03.2020 03:00", "29.03.2020 04:00", "0", "3")
    path = write(tmp_path, text)
    with caplog.at_level(logging.WARNING, logger="nnems.data.readers"):
        series, _ = read_entsoe_load(path)
    assert series.tolist() == [1.0, 3.0]
    expected = pd.DatetimeIndex(["2020-03-29T00:00Z", "2020-03-29T01:00Z"], name="time")
    assert series.index.equals(expected)
    (repair,) = series.attrs["repairs"]
    assert repair.startswith(f"{path}, line 3: dropped interval '29.03.2020 02:00 - 29.03.2020")
    assert f"missing value {missing!r}" in repair
    assert "2020-03-29T02:00:00 does not exist in Europe/Brussels" in repair
    assert repair in caplog.text


def test_entsoe_listed_spring_quarter_hours_without_value_are_dropped(tmp_path: Path) -> None:
    text = ENTSOE_HEADER
    for hour, value in ((1, "10"), (2, "N/A"), (3, "30")):
        for minute in (0, 15, 30, 45):
            end_hour, end_minute = divmod(hour * 60 + minute + 15, 60)
            text += entsoe_row(
                f"29.03.2020 {hour:02d}:{minute:02d}",
                f"29.03.2020 {end_hour:02d}:{end_minute:02d}",
                "0",
                value,
            )
    series, _ = read_entsoe_load(write(tmp_path, text))
    assert series.tolist() == [10.0, 30.0]
    assert len(series.attrs["repairs"]) == 4


def test_entsoe_quarter_hours_are_averaged_to_hours(tmp_path: Path) -> None:
    text = ENTSOE_HEADER
    for minute, value in zip((0, 15, 30, 45), (100, 200, 300, 400), strict=True):
        end = minute + 15
        end_text = f"01.05.2020 {end // 60:02d}:{end % 60:02d}"
        text += entsoe_row(f"01.05.2020 00:{minute:02d}", end_text, "0", str(value))
    series, _ = read_entsoe_load(write(tmp_path, text))
    assert series.tolist() == [250.0]


def test_entsoe_hour_with_a_missing_quarter_is_nan(tmp_path: Path) -> None:
    text = ENTSOE_HEADER
    for minute, value in zip((0, 15, 30, 45), ("100", "-", "300", "400"), strict=True):
        end = minute + 15
        end_text = f"01.05.2020 {end // 60:02d}:{end % 60:02d}"
        text += entsoe_row(f"01.05.2020 00:{minute:02d}", end_text, "0", value)
    series, _ = read_entsoe_load(write(tmp_path, text))
    assert np.isnan(series.iloc[0])


def test_entsoe_non_numeric_value_names_the_line(tmp_path: Path) -> None:
    text = ENTSOE_HEADER + entsoe_row("01.05.2020 00:00", "01.05.2020 01:00", "1", "12a")
    with pytest.raises(InputDataError, match="line 2: value '12a'"):
        read_entsoe_load(write(tmp_path, text))


def test_entsoe_without_load_column_raises(tmp_path: Path) -> None:
    text = ENTSOE_HEADER.replace("Actual Total Load", "Actual Load") + entsoe_row(
        "01.05.2020 00:00", "01.05.2020 01:00", "1", "2"
    )
    with pytest.raises(InputDataError, match="line 1"):
        read_entsoe_load(write(tmp_path, text))


# --- dispatch ----------------------------------------------------------------------------


def test_read_profile_dispatches_on_format(tmp_path: Path) -> None:
    series, unit = read_profile(write(tmp_path, PVGIS), "pvgis")
    assert (series.tolist(), unit) == ([0.0, 0.0, 35.2], "W/m2")


def test_read_profile_unknown_format_raises(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unknown profile format"):
        read_profile(write(tmp_path, PLAIN), "xlsx")
