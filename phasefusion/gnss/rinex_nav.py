"""GPS broadcast navigation files: RINEX 2.10/2.11 (type N) and 3.00-3.05 (GPS-only or mixed).

Layouts, read by column slicing (RINEX 2.11 tables A3/A4; RINEX 3.04 navigation header and GPS tables):

- header records carry their label in columns 61-80: ``ION ALPHA`` / ``ION BETA`` (2X,4D12.4,
  RINEX 2), ``IONOSPHERIC CORR`` GPSA / GPSB (A4,1X,4D12.4, RINEX 3), ``LEAP SECONDS`` (I6);
- a GPS record is eight lines. Its first holds the satellite, t_oc as a GPS-time calendar date and
  af0, af1, af2: ``I2,1X,I2.2,4(1X,I2),F5.1,3D19.12`` in RINEX 2 (a 22-column prefix, two-digit
  year), ``A1,I2.2,1X,I4,5(1X,I2.2),3D19.12`` in RINEX 3 (23 columns). Seven BROADCAST ORBIT lines
  follow, ``3X,4D19.12`` (RINEX 2) or ``4X,4D19.12`` (RINEX 3).

A record starts on any line whose first three columns are not blank (continuation lines are
indented), so other systems' records are skipped whatever their length (``MIN_RECORD_LINES``).
Blank fields read as zero (writers leave trailing spares out); D and E exponents are both read.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from ..constants import SECONDS_PER_WEEK
from ..errors import PhasefusionError
from ..gpstime import gps_seconds
from .ephemeris import BroadcastEphemeris

FIELD_WIDTH = 19  # D19.12
GPS_RECORD_LINES = 8
# fewest lines a record of each other system has (RINEX 3.04; a 3.05 GLONASS record has 5)
MIN_RECORD_LINES = {"R": 4, "S": 4, "E": 8, "C": 8, "J": 8, "I": 8}

# The values of a GPS record in file order: af0-af2 after the epoch, then BROADCAST ORBIT 1-7.
# Names are BroadcastEphemeris fields; the others are read (and checked) but not kept.
RECORD_FIELDS = (
    ("af0_s", "af1_sps", "af2_sps2"),
    ("iode", "crs_m", "delta_n_radps", "m0_rad"),
    ("cuc_rad", "e", "cus_rad", "sqrt_a_sqrtm"),
    ("toe_tow_s", "cic_rad", "omega0_rad", "cis_rad"),
    ("i0_rad", "crc_m", "omega_rad", "omega_dot_radps"),
    ("idot_radps", "l2_codes", "week", "l2p_flag"),
    ("sv_accuracy_m", "health", "tgd_s", "iodc"),
    ("transmission_tow_s", "fit_interval_h"),
)
_COLUMN = {name: k for k, name in enumerate(n for line in RECORD_FIELDS for n in line)}
_WHOLE = ("iode", "health", "iodc")


@dataclass(frozen=True)
class NavigationData:
    """What the navigation files give a run.

    Attributes:
        ephemeris: GPS records of all files, exact duplicates (same prn, t_oe, IODE) dropped,
            sorted by prn, then t_oe (then IODE).
        klobuchar_alpha: α0-α3 (s, s/semicircle, s/semicircle², s/semicircle³) of the first file
            that has them, or None.
        klobuchar_beta: β0-β3 (s, s/semicircle, ...), or None.
        leap_seconds: GPS - UTC (s) of the first file that states it, or None.
        skipped: records of other systems skipped, by system letter (e.g. {"R": 12, "E": 40}).
        files: the paths read, in order.
    """

    ephemeris: BroadcastEphemeris
    klobuchar_alpha: tuple[float, float, float, float] | None
    klobuchar_beta: tuple[float, float, float, float] | None
    leap_seconds: int | None
    skipped: dict[str, int]
    files: tuple[str, ...]


@dataclass(frozen=True)
class _Header:
    version: float
    alpha: tuple[float, float, float, float] | None
    beta: tuple[float, float, float, float] | None
    leap_seconds: int | None
    n_lines: int  # line number of END OF HEADER


@dataclass(frozen=True)
class _FileRecords:
    header: _Header
    prn: list[int]
    toc_s: list[float]
    values: list[list[float]]  # one row of len(_COLUMN) per GPS record
    skipped: dict[str, int]


def read_navigation(paths: str | os.PathLike | Iterable[str | os.PathLike]) -> NavigationData:
    """Read and merge GPS broadcast navigation files.

    Args:
        paths: one path or a sequence of paths (RINEX 2.10/2.11 ``N`` or 3.00-3.05 files).
    Returns:
        NavigationData; Klobuchar and leap-second values come from the first file holding them.
    Raises:
        PhasefusionError: a file is missing, not a navigation file, of an unsupported version,
            truncated, holds an unreadable number (the message names the line), or has no GPS records.
    """
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    paths = [os.fspath(p) for p in paths]
    if not paths:
        raise PhasefusionError(None, "no navigation files given")
    files = [_read_file(p) for p in paths]
    skipped: dict[str, int] = {}
    for f in files:
        for system, count in f.skipped.items():
            skipped[system] = skipped.get(system, 0) + count
    eph = _ephemeris(
        np.array([p for f in files for p in f.prn], int),
        np.array([t for f in files for t in f.toc_s], float),
        np.array([v for f in files for v in f.values], float).reshape(-1, len(_COLUMN)),
    )
    return NavigationData(
        ephemeris=_unique_sorted(eph),
        klobuchar_alpha=next((f.header.alpha for f in files if f.header.alpha is not None), None),
        klobuchar_beta=next((f.header.beta for f in files if f.header.beta is not None), None),
        leap_seconds=next((f.header.leap_seconds for f in files if f.header.leap_seconds is not None), None),
        skipped=skipped,
        files=tuple(paths),
    )


def _lines(path: str) -> list[str]:
    """The file's lines, without line ends (universal newlines: CR LF files read the same)."""
    try:
        with open(path, "r", encoding="ascii", errors="replace") as handle:
            text = handle.read()
    except FileNotFoundError:
        raise PhasefusionError(path, "file not found") from None
    except OSError as exc:
        raise PhasefusionError(path, f"cannot be read: {exc.strerror}") from None
    lines = text.split("\n")
    while lines and not lines[-1].strip():  # trailing blank lines end no record
        lines.pop()
    return lines


def _read_file(path: str) -> _FileRecords:
    """Header and GPS records of one file; other systems' records only counted."""
    lines = _lines(path)
    header = _read_header(path, lines)
    rinex2 = header.version < 3.0
    prn, toc, values, skipped = [], [], [], {}
    for first, stop in _record_spans(lines, header.n_lines):
        system = _system(path, first, lines[first], rinex2)
        need = GPS_RECORD_LINES if system == "G" else MIN_RECORD_LINES.get(system, 1)
        if stop - first < need or (system == "G" and stop - first > need):
            _wrong_length(path, lines, first, stop, system, need)
        if system != "G":
            skipped[system] = skipped.get(system, 0) + 1
            continue
        p, t, v = _gps_record(path, lines, first, rinex2)
        prn.append(p)
        toc.append(t)
        values.append(v)
    if not prn:
        others = ", ".join(f"{n} {s}" for s, n in sorted(skipped.items())) or "none"
        raise PhasefusionError(path, f"no GPS records in this navigation file "
                                     f"(records of other systems: {others})")
    return _FileRecords(header, prn, toc, values, skipped)


def _read_header(path: str, lines: list[str]) -> _Header:
    """Version check and the header values a run uses (labels in columns 61-80)."""
    if not lines or lines[0][60:80].strip() != "RINEX VERSION / TYPE":
        raise PhasefusionError(path, "line 1: not a RINEX file (no RINEX VERSION / TYPE)")
    version = _version(path, lines[0])
    values = {"ION ALPHA": None, "ION BETA": None, "GPSA": None, "GPSB": None, "LEAP SECONDS": None}
    for index, line in enumerate(lines[1:], start=1):
        label = line[60:80].strip()
        if label in ("ION ALPHA", "ION BETA"):  # RINEX 2.11 table A3: 2X,4D12.4
            values[label] = _numbers(path, index, line, 2, 12, 4)
        elif label == "IONOSPHERIC CORR" and line[:4] in ("GPSA", "GPSB"):  # RINEX 3: A4,1X,4D12.4
            values[line[:4]] = _numbers(path, index, line, 5, 12, 4)
        elif label == "LEAP SECONDS":  # I6
            try:
                values[label] = int(line[:6])
            except ValueError:
                raise PhasefusionError(path, f"line {index + 1}: unreadable LEAP SECONDS {line[:6]!r}") from None
        elif label == "END OF HEADER":
            alpha, beta = values["ION ALPHA"] or values["GPSA"], values["ION BETA"] or values["GPSB"]
            return _Header(version, alpha and tuple(alpha), beta and tuple(beta), values["LEAP SECONDS"],
                           n_lines=index + 1)
    raise PhasefusionError(path, "truncated header: no END OF HEADER record")


def _version(path: str, line: str) -> float:
    """RINEX version of a GPS navigation file (F9.2,11X,A1 file type), or a clear refusal."""
    try:
        version = float(line[:9])
    except ValueError:
        raise PhasefusionError(path, f"line 1: unreadable RINEX version {line[:9]!r}") from None
    kind = line[20:21]
    if version < 3.0 and kind in ("G", "H"):  # RINEX 2.11 sections 8.2 and 9.2
        what = "GLONASS" if kind == "G" else "geostationary (SBAS)"
        raise PhasefusionError(path, f"line 1: a RINEX 2 {what} navigation file; only GPS ('N') files are read")
    if kind != "N":
        raise PhasefusionError(path, f"line 1: a RINEX {kind!r} file, not a navigation file")
    if not 2.0 <= version < 4.0:
        raise PhasefusionError(path, f"line 1: RINEX version {version:.2f} navigation files are not "
                                     "supported (2.10-2.11 and 3.00-3.05 are)")
    return version


def _record_spans(lines: list[str], n_header_lines: int):
    """(first, stop) line indices of each record: a record starts where columns 1-3 are not blank."""
    starts = [i for i in range(n_header_lines, len(lines)) if lines[i][:3].strip()]
    if n_header_lines < len(lines) and (not starts or starts[0] != n_header_lines):
        starts.insert(0, n_header_lines)  # an indented line after the header: reported by the caller
    return zip(starts, starts[1:] + [len(lines)])


def _system(path: str, index: int, line: str, rinex2: bool) -> str:
    """System letter of the record whose first line is line ``index`` (0-based; RINEX 2 N: GPS)."""
    if rinex2 and line[:3].strip():
        return "G"
    if line[:1].isalpha() and line[1:3].strip().isdigit():
        return line[0]
    raise PhasefusionError(path, f"line {index + 1}: not the first line of a navigation record: {line[:23]!r}")


def _wrong_length(path: str, lines: list[str], first: int, stop: int, system: str, need: int):
    """Raise the error for a record with too few (or, for GPS, too many) lines."""
    count = stop - first
    number = lines[first][:2] if system == "G" and not lines[first][:1].isalpha() else lines[first][1:3]
    what = f"record {system}{number.strip().zfill(2)}"
    if count > need:
        raise PhasefusionError(path, f"line {first + need + 1}: {what} (from line {first + 1}) has "
                                     f"{count} lines, expected {need}")
    if stop == len(lines):
        raise PhasefusionError(path, f"line {first + 1}: {what} is truncated: the file ends at line {stop} "
                                     f"after {count} of its {need} lines")
    raise PhasefusionError(path, f"line {first + 1}: {what} has only {count} of its {need} lines "
                                 f"(the next record starts at line {stop + 1})")


def _gps_record(path: str, lines: list[str], first: int, rinex2: bool):
    """(prn, t_oc in absolute GPS seconds, the record's values in RECORD_FIELDS order)."""
    line = lines[first]
    prefix = 22 if rinex2 else 23
    prn, toc_s = _epoch(path, first, line[:prefix], rinex2)
    values = _numbers(path, first, line, prefix, FIELD_WIDTH, 3)
    indent = 3 if rinex2 else 4
    for k, names in enumerate(RECORD_FIELDS[1:], start=1):
        values += _numbers(path, first + k, lines[first + k], indent, FIELD_WIDTH, len(names))
    return prn, toc_s, values


def _epoch(path: str, index: int, text: str, rinex2: bool) -> tuple[int, float]:
    """Satellite number and t_oc (GPS-time calendar date) of a record's first line (line ``index``)."""
    try:
        if rinex2:  # I2,1X,I2.2,4(1X,I2),F5.1
            prn, yy, month, day, hour, minute = (int(text[i : i + 2]) for i in (0, 3, 6, 9, 12, 15))
            second = float(text[17:22])
            year = yy + (1900 if yy >= 80 else 2000)  # RINEX 2.11 section 6.5: 80-99 → 19xx
        else:  # A1,I2.2,1X,I4,5(1X,I2.2)
            prn, year = int(text[1:3]), int(text[4:8])
            month, day, hour, minute, second = (int(text[i : i + 2]) for i in (9, 12, 15, 18, 21))
        return prn, gps_seconds(year, month, day, hour, minute, second)
    except ValueError:
        raise PhasefusionError(path, f"line {index + 1}: unreadable record epoch {text!r}") from None


def _numbers(path: str, index: int, line: str, start: int, width: int, count: int) -> list[float]:
    """``count`` fixed-width Fortran reals from column ``start`` (0-based) of line ``index`` (0-based)."""
    values = []
    for k in range(count):
        a = start + k * width
        text = line[a : a + width]
        if not text.strip():
            values.append(0.0)  # blank field = zero
            continue
        if len(line) < a + width:  # numbers are right-aligned: a field cut short is a cut line
            raise PhasefusionError(path, f"line {index + 1}: field {k + 1} is cut short: {text.strip()!r}")
        try:
            value = float(text.replace("D", "E").replace("d", "e"))
        except ValueError:
            value = math.nan
        if not math.isfinite(value) or "_" in text:
            raise PhasefusionError(path, f"line {index + 1}: unreadable number {text.strip()!r} in field {k + 1}")
        values.append(value)
    return values


def _ephemeris(prn: np.ndarray, toc_s: np.ndarray, values: np.ndarray) -> BroadcastEphemeris:
    """Records from the parsed rows (n, len(RECORD_FIELDS) values), with t_oe's week made consistent.

    The week field is the GPS week of t_oe (RINEX 3.04 BROADCAST ORBIT 5, continuous, not mod
    1024), but writers near the week's end or before 1999 sometimes give the week of t_oc or of
    transmission, or a 10-bit week: the week is moved by whole weeks to put t_oe within half a
    week of t_oc, which comes from the record's own calendar date.
    """
    column = {name: values[:, k] for name, k in _COLUMN.items()}
    toe_tow_s, week_field = column["toe_tow_s"], np.rint(column["week"])
    week = week_field + np.round((toc_s - (week_field * SECONDS_PER_WEEK + toe_tow_s)) / SECONDS_PER_WEEK)
    fields = {f.name: column.get(f.name) for f in dataclasses.fields(BroadcastEphemeris)}
    fields.update({name: np.rint(column[name]) for name in _WHOLE})
    fields.update(prn=prn, toc_s=toc_s, week=week, toe_s=week * SECONDS_PER_WEEK + toe_tow_s)
    return BroadcastEphemeris(**fields)


def _unique_sorted(eph: BroadcastEphemeris) -> BroadcastEphemeris:
    """Drop repeats of (prn, t_oe, IODE), keeping the first read; sort by prn, t_oe, IODE."""
    order = np.lexsort((np.arange(len(eph)), eph.iode, eph.toe_s, eph.prn))
    key = np.column_stack([eph.prn[order], eph.toe_s[order], eph.iode[order]])
    first = np.ones(len(order), bool)
    first[1:] = np.any(key[1:] != key[:-1], axis=1)
    return eph.take(order[first])
