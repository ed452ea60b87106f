"""Readers of hourly irradiance and load files.

Every reader returns ``(series, unit)``: a float :class:`pandas.Series` on a tz-aware UTC
:class:`pandas.DatetimeIndex` named ``time``, and the unit string found in the file.
Readers only parse; they keep gaps, NaN values and odd spacing as found, so that
:func:`nnems.data.profiles.validate_hourly` can report them. Every problem in a file raises
:class:`InputDataError`, whose message names the file, the line (1-based, as an editor
shows it) and the problem.

Files are read as UTF-8 (a UTF-8 byte-order mark is dropped). A file that is not UTF-8 but
is text is read as cp1252 (Windows-1252, which covers Latin-1's printable characters, as
European tools still export), and a file with a UTF-16 byte-order mark as UTF-16; both are
logged. Compressed (gzip), ZIP (e.g. ``.xlsx``) and other binary files are refused, naming
what was found. Each such decision, and every row a reader drops, is kept as a message in
``series.attrs["repairs"]`` (a list of str) and logged as a warning.

Formats
-------
``plain``
    The project's own format, see :func:`read_plain_csv`.
``pvgis``
    A PVGIS 5.x "hourly radiation" (seriescalc) CSV export, see :func:`read_pvgis_hourly`.
``entsoe``
    An ENTSO-E Transparency Platform "Actual Total Load" CSV export, see
    :func:`read_entsoe_load`.
"""

from __future__ import annotations

import csv
import logging
import re
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path
from zoneinfo import ZoneInfo, ZoneInfoNotFoundError

import numpy as np
import pandas as pd

logger = logging.getLogger(__name__)

__all__ = [
    "InputDataError",
    "read_entsoe_load",
    "read_plain_csv",
    "read_profile",
    "read_pvgis_hourly",
]

FORMATS = ("plain", "pvgis", "entsoe")

# "<quantity> [<unit>]", e.g. "irradiance [W/m2]".
_HEADER_WITH_UNIT = re.compile(r"^\s*(?P<quantity>[^\[\]]*?)\s*\[(?P<unit>[^\[\]]+)\]\s*$")
_PVGIS_TIME = re.compile(r"^\d{8}:\d{4}$")
# "01.05.2020 00:00 - 01.05.2020 01:00", optionally followed by a "(CET)" style suffix.
_ENTSOE_INTERVAL = re.compile(
    r"^\s*(?P<start>\d{2}\.\d{2}\.\d{4} \d{2}:\d{2})\s*-\s*"
    r"(?P<end>\d{2}\.\d{2}\.\d{4} \d{2}:\d{2})\s*(\([^)]*\))?\s*$"
)
_ENTSOE_MISSING = {"", "-", "N/A", "n/e", "NaN", "nan"}
# ENTSO-E's CET/CEST is the common central European rule; any zone using it will do.
_ENTSOE_LOCAL_ZONE = "Europe/Brussels"
# Files that are not text, by their first bytes.
_MAGIC_BYTES = (
    (b"\x1f\x8b", "gzip-compressed data (magic bytes 1f 8b); decompress it first, e.g. gunzip"),
    (
        b"PK\x03\x04",
        "a ZIP archive (magic bytes 50 4b 03 04; an .xlsx workbook?); export the sheet as CSV",
    ),
)
# UTF-32 before UTF-16: the UTF-32-LE mark starts with the UTF-16-LE one.
_BYTE_ORDER_MARKS = (
    (b"\xff\xfe\x00\x00", "utf-32"),
    (b"\x00\x00\xfe\xff", "utf-32"),
    (b"\xff\xfe", "utf-16"),
    (b"\xfe\xff", "utf-16"),
)
# C0 control characters other than tab, line feed, form feed and carriage return.
_CONTROL_CHARACTER = re.compile(r"[\x00-\x08\x0b\x0e-\x1f\x7f]")


class InputDataError(ValueError):
    """A raw input file that cannot be read; the message names file, line and problem."""


def _error(path: Path, line: int | None, problem: str) -> InputDataError:
    where = f"{path}" if line is None else f"{path}, line {line}"
    return InputDataError(f"{where}: {problem}")


def _line_of(raw: bytes, offset: int) -> int:
    """1-based line number of byte ``offset`` in ``raw``."""
    return raw.count(b"\n", 0, offset) + 1


def _decode(path: Path, raw: bytes) -> tuple[str, list[str]]:
    """Text of the file's bytes and the notes on how it was decoded.

    Order of the tests: magic bytes of compressed or archive files, byte-order marks
    (UTF-16/32 contain NUL bytes, so they come before the NUL test), NUL bytes (binary,
    or UTF-16 without a byte-order mark), UTF-8, then cp1252. cp1252 leaves five bytes
    undefined and its result is refused if it holds control characters, so that binary
    data is not read as text.
    """
    for magic, found in _MAGIC_BYTES:
        if raw.startswith(magic):
            raise _error(path, None, f"not a text file: {found}")
    for bom, encoding in _BYTE_ORDER_MARKS:
        if raw.startswith(bom):
            try:
                text = raw.decode(encoding)
            except UnicodeDecodeError as exc:
                raise _error(
                    path,
                    None,
                    f"starts with a {encoding.upper()} byte-order mark but byte {exc.start} "
                    f"is not {encoding.upper()}; convert it, e.g. "
                    f"iconv -f {encoding.upper()} -t UTF-8",
                ) from None
            note = f"{path}: read as {encoding.upper()} (byte-order mark {bom.hex(' ')})"
            return text, [note]
    nul = raw.find(b"\x00")
    if nul >= 0:
        head = raw[:4096]
        if len(head) >= 4 and head[1::2].count(0) == len(head[1::2]):
            guess = "UTF-16LE"
        elif len(head) >= 4 and head[0::2].count(0) == len(head[0::2]):
            guess = "UTF-16BE"
        else:
            raise _error(
                path,
                _line_of(raw, nul),
                f"not a text file: NUL byte at byte {nul} (binary data?)",
            )
        raise _error(
            path,
            None,
            f"looks like {guess} text without a byte-order mark (every other byte is NUL); "
            f"convert it, e.g. iconv -f {guess} -t UTF-8",
        )
    try:
        return raw.decode("utf-8-sig"), []
    except UnicodeDecodeError as exc:
        first_bad = exc.start
    try:
        text = raw.decode("cp1252")
    except UnicodeDecodeError as exc:
        raise _error(
            path,
            _line_of(raw, exc.start),
            f"neither UTF-8 nor cp1252 text (byte 0x{raw[exc.start]:02x}); convert it to "
            "UTF-8, e.g. iconv -f <its encoding> -t UTF-8",
        ) from None
    control = _CONTROL_CHARACTER.search(text)
    if control is not None:
        raise _error(
            path,
            text.count("\n", 0, control.start()) + 1,
            f"not a text file: control character {control.group()!r} (binary data?)",
        )
    note = (
        f"{path}: not UTF-8 (byte 0x{raw[first_bad]:02x} at line {_line_of(raw, first_bad)}); "
        "read as cp1252 (Windows-1252 / Latin-1)"
    )
    return text, [note]


def _read_lines(path: Path) -> tuple[list[str], list[str]]:
    """Lines of a text file and the notes on its decoding; refuses empty and truncated files.

    See :func:`_decode` for the encodings read; each note is logged as a warning.

    A file whose last line has no line end is treated as truncated: every writer this
    project reads from ends its last line, and a cut line can otherwise look valid
    (``...,12`` cut from ``...,125``).
    """
    try:
        raw = path.read_bytes()
    except FileNotFoundError as exc:
        raise _error(path, None, "file not found") from exc
    text, notes = _decode(path, raw)
    for note in notes:
        logger.warning(note)
    if not text.strip():
        raise _error(path, None, "file is empty")
    if not text.endswith(("\n", "\r")):
        n_lines = len(text.splitlines())
        raise _error(path, n_lines, "last line has no line end: file truncated?")
    return text.splitlines(), notes


def read_text_lines(path: str | Path) -> list[str]:
    """The lines of a small text input file, decoded as :func:`_read_lines` does (UTF-8, a
    byte-order mark, or cp1252, each logged); empty, truncated and binary files raise
    :class:`InputDataError` naming the file."""
    return _read_lines(Path(path))[0]


def _to_float(text: str, path: Path, line: int, missing: set[str] | None = None) -> float:
    """Parse a numeric field; ``missing`` tokens (and an empty field) become NaN.

    Infinite values (``inf``, ``-inf``, or a number too large for a float, such as
    ``1e999``) raise: no profile has them, and later checks would only see a NaN.
    """
    token = text.strip()
    if token == "" or (missing is not None and token in missing):
        return np.nan
    try:
        value = float(token)
    except ValueError:
        raise _error(path, line, f"value {text!r} is not a number") from None
    if np.isinf(value):
        raise _error(path, line, f"value {text!r} is infinite")
    return value


def _zone(timezone: str, path: Path) -> ZoneInfo:
    try:
        return ZoneInfo(timezone)
    except (ZoneInfoNotFoundError, ValueError):
        raise _error(path, None, f"unknown time zone {timezone!r}") from None


def _localise(naive: datetime, zone: ZoneInfo, path: Path, line: int, fold: int = 0) -> datetime:
    """Attach ``zone`` to a wall-clock time, refusing a time that does not exist.

    ``fold`` picks the occurrence of an ambiguous time (0 = first, daylight saving time;
    1 = second, standard time); callers decide whether ambiguity is acceptable.
    """
    first = naive.replace(tzinfo=zone, fold=0)
    second = naive.replace(tzinfo=zone, fold=1)
    if first.utcoffset() == second.utcoffset():
        return first
    round_trip = first.astimezone(UTC).astimezone(zone).replace(tzinfo=None)
    if round_trip != naive:
        raise _error(
            path,
            line,
            f"local time {naive.isoformat()} does not exist in {zone.key} "
            "(clocks jump forward over it)",
        )
    return naive.replace(tzinfo=zone, fold=fold)


def _exists(naive: datetime, zone: ZoneInfo) -> bool:
    """False for a wall-clock time that the spring change of ``zone`` skips."""
    first = naive.replace(tzinfo=zone, fold=0)
    return first.astimezone(UTC).astimezone(zone).replace(tzinfo=None) == naive


def _is_ambiguous(naive: datetime, zone: ZoneInfo) -> bool:
    first = naive.replace(tzinfo=zone, fold=0)
    second = naive.replace(tzinfo=zone, fold=1)
    round_trip = first.astimezone(UTC).astimezone(zone).replace(tzinfo=None)
    return first.utcoffset() != second.utcoffset() and round_trip == naive


def _series(times: list[datetime], values: list[float], name: str) -> pd.Series:
    index = pd.DatetimeIndex(pd.to_datetime(times, utc=True), name="time")
    return pd.Series(np.asarray(values, dtype=float), index=index, name=name)


def _csv_rows(lines: list[str], first_line: int) -> Iterator[tuple[int, list[str]]]:
    """``(line number, fields)`` for lines starting at 1-based line ``first_line``."""
    for offset, fields in enumerate(csv.reader(lines[first_line - 1 :])):
        yield first_line + offset, fields


def read_plain_csv(path: str | Path, *, timezone: str | None = None) -> tuple[pd.Series, str]:
    """Read a profile in the project's plain CSV format.

    The format: a header ``time,<quantity> [<unit>]`` (e.g. ``time,irradiance [W/m2]``),
    then one line per sample, ``<ISO 8601 time>,<value>``, for example
    ``2020-05-01T00:00:00+00:00,12.5``. A value is the quantity *at* that time. An empty
    value or ``NaN`` is read as NaN and left for validation to report.

    Parameters
    ----------
    path : str or pathlib.Path
        The CSV file.
    timezone : str, optional
        IANA zone name (e.g. ``"Europe/Oslo"``) for timestamps written without offset.
        Without it such timestamps raise. Wall-clock times that do not exist (spring
        forward) or exist twice (fall back) in that zone raise, naming the line.

    Returns
    -------
    series : pandas.Series
        Values on a UTC ``DatetimeIndex`` named ``time``; the series is named after the
        quantity in the header.
    unit : str
        The unit from the header's brackets.

    Raises
    ------
    InputDataError
        Empty or truncated file, a header without unit, a line without exactly two
        fields, an unparseable or naive timestamp, a non-numeric or infinite value, a file
        mixing timestamps with and without offset, or a file that is not text.
    """
    path = Path(path)
    lines, repairs = _read_lines(path)
    header = next(csv.reader(lines[:1]))
    if len(header) != 2 or header[0].strip() != "time":
        raise _error(path, 1, f"header must be 'time,<quantity> [<unit>]', got {lines[0]!r}")
    match = _HEADER_WITH_UNIT.match(header[1])
    if match is None or not match["quantity"]:
        raise _error(path, 1, f"column {header[1]!r} has no '<quantity> [<unit>]' form")
    quantity, unit = match["quantity"], match["unit"].strip()
    zone = _zone(timezone, path) if timezone is not None else None

    times: list[datetime] = []
    values: list[float] = []
    saw_naive = saw_aware = False
    for line, fields in _csv_rows(lines, 2):
        if len(fields) != 2:
            raise _error(path, line, f"expected 2 fields (time, value), found {len(fields)}")
        try:
            stamp = datetime.fromisoformat(fields[0].strip())
        except ValueError:
            raise _error(path, line, f"timestamp {fields[0]!r} is not ISO 8601") from None
        if stamp.tzinfo is None:
            saw_naive = True
            if zone is None:
                raise _error(
                    path,
                    line,
                    f"timestamp {fields[0]!r} has no UTC offset; write the offset "
                    "(e.g. +00:00) or pass timezone='<IANA zone>'",
                )
            if _is_ambiguous(stamp, zone):
                raise _error(
                    path,
                    line,
                    f"local time {stamp.isoformat()} exists twice in {zone.key} (clocks "
                    "fall back); write the UTC offset to say which is meant",
                )
            stamp = _localise(stamp, zone, path, line)
        else:
            saw_aware = True
        if saw_naive and saw_aware:
            raise _error(path, line, "file mixes timestamps with and without UTC offset")
        times.append(stamp)
        values.append(_to_float(fields[1], path, line, missing={"NaN", "nan"}))
    if not times:
        raise _error(path, len(lines), "no data lines after the header")
    series = _series(times, values, quantity)
    series.attrs["repairs"] = repairs
    return series, unit


def read_pvgis_hourly(path: str | Path) -> tuple[pd.Series, str]:
    """Read global irradiance from a PVGIS 5.x hourly radiation (seriescalc) CSV export.

    The export has metadata lines (latitude, longitude, database, slope, ...), a header
    starting with ``time,``, one line per hour, a blank line and a footer explaining the
    columns. Times are UTC, written ``20200501:0010``; the minute is where PVGIS's
    (satellite) sample sits inside the hour. The time is **floored to the hour**, so
    ``20200501:0010`` becomes 2020-05-01 00:00 UTC; the minute found is kept in
    ``series.attrs["sample_minute"]`` (a sorted list) for whoever needs the exact timing.

    The global irradiance is ``G(i)``; an export with components only gives
    ``Gb(i) + Gd(i) + Gr(i)``. ``G(i)`` is on the plane of the array; it is the global
    horizontal irradiance only for a horizontal plane. The slope read from the metadata
    is kept in ``series.attrs["slope_deg"]`` (None when absent) and a non-zero slope is
    logged as a warning.

    Parameters
    ----------
    path : str or pathlib.Path
        The CSV export.

    Returns
    -------
    series : pandas.Series
        Irradiance [W/m2] on a UTC ``DatetimeIndex`` named ``time``.
    unit : str
        ``"W/m2"``.

    Raises
    ------
    InputDataError
        No header line, no irradiance column, a line with the wrong number of fields, an
        unparseable time, a non-numeric or infinite value, a truncated file or one that is
        not text.
    """
    path = Path(path)
    lines, repairs = _read_lines(path)
    header_line = next(
        (number for number, text in enumerate(lines, start=1) if text.startswith("time,")),
        None,
    )
    if header_line is None:
        raise _error(path, None, "no header line starting with 'time,' (not a PVGIS export?)")
    slope_deg = _pvgis_slope(lines[: header_line - 1])
    columns = [name.strip() for name in lines[header_line - 1].split(",")]
    if "G(i)" in columns:
        global_columns = [columns.index("G(i)")]
    elif all(name in columns for name in ("Gb(i)", "Gd(i)", "Gr(i)")):
        global_columns = [columns.index(name) for name in ("Gb(i)", "Gd(i)", "Gr(i)")]
    else:
        raise _error(path, header_line, f"no G(i) nor Gb(i), Gd(i), Gr(i) column in {columns}")

    times: list[datetime] = []
    values: list[float] = []
    minutes: set[int] = set()
    for line in range(header_line + 1, len(lines) + 1):
        text = lines[line - 1]
        if not text.strip():
            break  # the footer follows the first blank line
        fields = text.split(",")
        if len(fields) != len(columns):
            raise _error(
                path, line, f"expected {len(columns)} fields like the header, found {len(fields)}"
            )
        token = fields[0].strip()
        if _PVGIS_TIME.match(token) is None:
            raise _error(path, line, f"time {token!r} is not like 20200501:0010")
        try:
            stamp = datetime.strptime(token, "%Y%m%d:%H%M").replace(tzinfo=UTC)
        except ValueError:
            raise _error(path, line, f"time {token!r} is not a valid date and time") from None
        minutes.add(stamp.minute)
        times.append(stamp.replace(minute=0))
        values.append(sum(_to_float(fields[i], path, line) for i in global_columns))
    if not times:
        raise _error(path, header_line, "no data lines after the header")
    series = _series(times, values, "irradiance")
    series.attrs["sample_minute"] = sorted(minutes)
    series.attrs["slope_deg"] = slope_deg
    series.attrs["repairs"] = repairs
    return series, "W/m2"


def _pvgis_slope(metadata: list[str]) -> float | None:
    """The plane's slope [deg] from PVGIS metadata lines like ``Slope: 35 deg.``."""
    for text in metadata:
        match = re.match(r"^\s*Slope:\s*(?P<deg>-?[\d.]+)", text)
        if match:
            slope = float(match["deg"])
            if slope != 0.0:
                logger.warning(
                    "PVGIS export has slope %s deg: G(i) is plane-of-array, not GHI", slope
                )
            return slope
    return None


def read_entsoe_load(path: str | Path) -> tuple[pd.Series, str]:
    """Read the actual total load from an ENTSO-E Transparency "Actual Total Load" export.

    The export has a time column ``"Time (CET/CEST)"`` or ``"Time (UTC)"`` with intervals
    like ``"01.05.2020 00:00 - 01.05.2020 01:00"``, a forecast column and the column
    ``"Actual Total Load [MW] - BZN|NO3"`` (any area). An interval's value is stamped
    with the interval's start. Missing values (``-``, ``N/A``, ``n/e``, empty) become NaN
    and are kept for validation to report.

    Local CET/CEST times are converted with the daylight saving rule: the spring hour
    that does not exist may appear only with a missing value, and that row is dropped and
    reported in ``series.attrs["repairs"]`` (with a number it raises), and the autumn hour that
    exists twice appears twice in the export, first in summer time, then in winter time;
    the order of the lines decides which is which. Sub-hourly exports (15 or 30 min) are
    averaged to hours; an hour with any missing sub-interval is NaN, not an average of
    fewer values.

    Parameters
    ----------
    path : str or pathlib.Path
        The CSV export.

    Returns
    -------
    series : pandas.Series
        Load [MW] on a UTC ``DatetimeIndex`` named ``time``, hourly.
    unit : str
        The unit from the load column's brackets, ``"MW"``.

    Raises
    ------
    InputDataError
        Missing columns, a malformed interval, a nonexistent local time with a value, a
        local time appearing more than twice, a non-numeric or infinite value, an interval
        length other than 15, 30 or 60 minutes, a truncated file or one that is not text.
    """
    path = Path(path)
    lines, repairs = _read_lines(path)
    rows = _csv_rows(lines, 1)
    _, header = next(rows)
    header = [name.strip() for name in header]
    time_column = next(
        (i for i, name in enumerate(header) if re.match(r"^(Time|MTU) \(", name)), None
    )
    load_column = next(
        (i for i, name in enumerate(header) if name.startswith("Actual Total Load")), None
    )
    if time_column is None or load_column is None:
        raise _error(
            path, 1, f"need a 'Time (...)' and an 'Actual Total Load [...]' column, got {header}"
        )
    unit_match = re.search(r"[\[(](?P<unit>[^\])]+)[\])]", header[load_column])
    if unit_match is None:
        raise _error(path, 1, f"no unit in column {header[load_column]!r}")
    unit = unit_match["unit"].strip()
    zone_label = header[time_column]
    if "UTC" in zone_label:
        zone = None
    elif "CET" in zone_label:
        zone = ZoneInfo(_ENTSOE_LOCAL_ZONE)
    else:
        raise _error(path, 1, f"time column {zone_label!r} is neither UTC nor CET/CEST")

    starts: list[datetime] = []
    values: list[float] = []
    durations: set[float] = set()
    seen_ambiguous: dict[datetime, int] = {}
    for line, fields in rows:
        if len(fields) != len(header):
            raise _error(path, line, f"expected {len(header)} fields, found {len(fields)}")
        match = _ENTSOE_INTERVAL.match(fields[time_column])
        if match is None:
            raise _error(
                path,
                line,
                f"interval {fields[time_column]!r} is not like "
                "'01.05.2020 00:00 - 01.05.2020 01:00'",
            )
        try:
            start = datetime.strptime(match["start"], "%d.%m.%Y %H:%M")
            end = datetime.strptime(match["end"], "%d.%m.%Y %H:%M")
        except ValueError:
            raise _error(path, line, f"interval {fields[time_column]!r} is not a date") from None
        value = _to_float(fields[load_column], path, line, missing=_ENTSOE_MISSING)
        if zone is not None and not _exists(start, zone) and np.isnan(value):
            # Real exports list the skipped spring hour with a missing value; it has no
            # data and no UTC time, so the row goes (a number there still raises below).
            message = (
                f"{path}, line {line}: dropped interval {fields[time_column].strip()!r} "
                f"with missing value {fields[load_column].strip()!r}: local time "
                f"{start.isoformat()} does not exist in {zone.key} (clocks jump forward)"
            )
            logger.warning(message)
            repairs.append(message)
            continue
        # Wall-clock lengths; only used to find the resolution (DST intervals are odd).
        durations.add((end - start).total_seconds() / 60.0)
        if zone is None:
            stamp = start.replace(tzinfo=UTC)
        else:
            fold = 0
            if _is_ambiguous(start, zone):
                fold = seen_ambiguous.get(start, -1) + 1
                if fold > 1:
                    raise _error(path, line, f"local time {start} appears more than twice")
                seen_ambiguous[start] = fold
            stamp = _localise(start, zone, path, line, fold=fold)
        starts.append(stamp)
        values.append(value)
    if not starts:
        raise _error(path, 1, "no data lines after the header")

    step = _entsoe_step(durations, path)
    series = _series(starts, values, "load")
    if step < 60:
        series = _hourly_mean_strict(series, per_hour=60 // step)
    series.attrs["repairs"] = repairs
    return series, unit


def _entsoe_step(durations: set[float], path: Path) -> int:
    """The export's resolution [min]: the common wall-clock interval length.

    An interval crossing a DST change has an odd wall-clock length (0 or 120 minutes for
    hours); those are ignored when the rest agree.
    """
    regular = {d for d in durations if d in (15.0, 30.0, 60.0)}
    if len(regular) != 1:
        raise _error(
            path, None, f"interval lengths {sorted(durations)} min are not one of 15, 30, 60"
        )
    return int(regular.pop())


def _hourly_mean_strict(series: pd.Series, per_hour: int) -> pd.Series:
    """Hourly mean of sub-hourly values; NaN unless all ``per_hour`` values are present."""
    hours = series.index.floor("h")
    grouped = series.groupby(hours)
    complete = grouped.count() == per_hour
    hourly = grouped.mean().where(complete)
    hourly.index.name = "time"
    hourly.name = series.name
    return hourly.astype(float)


def read_profile(path: str | Path, fmt: str, timezone: str | None = None) -> tuple[pd.Series, str]:
    """Read an hourly profile in format ``fmt``.

    Parameters
    ----------
    path : str or pathlib.Path
        The file.
    fmt : {"plain", "pvgis", "entsoe"}
        The file format; see the module docstring.
    timezone : str, optional
        IANA zone for naive timestamps of the ``plain`` format. PVGIS (UTC) and ENTSO-E
        (zone in the header) files state their zone, so it is ignored for them.

    Returns
    -------
    series : pandas.Series
        Values on a UTC ``DatetimeIndex`` named ``time``.
    unit : str
        The unit stated by the file.
    """
    if fmt == "plain":
        return read_plain_csv(path, timezone=timezone)
    if fmt == "pvgis":
        return read_pvgis_hourly(path)
    if fmt == "entsoe":
        return read_entsoe_load(path)
    raise ValueError(f"unknown profile format {fmt!r}; expected one of {FORMATS}")
