"""RINEX 2.10-3.05 observation files → GPS observations of one receiver, one row per epoch × satellite.

Our own reader, slicing fixed columns: it names the line of a garbled record, which a user needs
and neither georinex nor cssrlib reports, and is much faster than georinex (an xarray per epoch).
Signals: per frequency the first observation code a satellite has, in this order (RINEX 2 in brackets):

    L1 phase  L1C L1W L1P L1X L1S L1L L1Y L1M       (L1)
    L1 code   C1C C1W C1P C1X C1S C1L C1Y C1M       (C1, P1)
    L2 phase  L2W L2P L2X L2L L2S L2C L2D L2Y L2M   (L2)
    L2 code   C2W C2P C2X C2L C2S C2C C2D C2Y C2M   (P2, C2)

with C/N0 from the matching S codes. Epoch flags 2-5 (events with header records) and 6 (cycle
slip records) are skipped; flag 1 (power failure) keeps its data and marks the epoch. Only GPS is
kept; other systems' records are counted.
"""

from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import PhasefusionError
from ..gpstime import GPS_EPOCH
from .rinex_header import ObsHeader, _open, read_obs_header

PHASE_PREFERENCE = (
    ("L1C", "L1W", "L1P", "L1X", "L1S", "L1L", "L1Y", "L1M", "L1"),
    ("L2W", "L2P", "L2X", "L2L", "L2S", "L2C", "L2D", "L2Y", "L2M", "L2"),
)
CODE_PREFERENCE = (
    ("C1C", "C1W", "C1P", "C1X", "C1S", "C1L", "C1Y", "C1M", "C1", "P1"),
    ("C2W", "C2P", "C2X", "C2L", "C2S", "C2C", "C2D", "C2Y", "C2M", "P2", "C2"),
)
FIELD = 16  # F14.3 + LLI + SSI


@dataclass(frozen=True)
class Observations:
    """One receiver's GPS observations.

    Attributes:
        path: the file.
        header: its header.
        t0_s: whole GPS second at or before the first epoch; times below are relative to it.
        epoch_rel_s: (k,) epoch tags in receiver time.
        epoch_flag: (k,) 0 or 1 (power failure before this epoch).
        clock_offset_s: (k,) receiver clock offset from the epoch records (NaN where absent).
        epoch: (m,) epoch index of each row; prn: (m,) satellite number.
        code_m, phase_cycles: (m, 2) L1 and L2 (NaN where absent).
        lli, ssi: (m, 2) loss-of-lock and signal-strength digits of the phases (0 where blank).
        cn0_dbhz: (m, 2) C/N0 from S observations (NaN where absent).
        phase_code: (m, 2) index into PHASE_PREFERENCE[f] of the signal used (-1 where none).
        skipped: records of other satellite systems, per system letter.
    """

    path: Path
    header: ObsHeader
    t0_s: float
    epoch_rel_s: np.ndarray
    epoch_flag: np.ndarray
    clock_offset_s: np.ndarray
    epoch: np.ndarray
    prn: np.ndarray
    code_m: np.ndarray
    phase_cycles: np.ndarray
    lli: np.ndarray
    ssi: np.ndarray
    cn0_dbhz: np.ndarray
    phase_code: np.ndarray
    skipped: dict

    @property
    def n_epochs(self) -> int:
        return self.epoch_rel_s.shape[0]


def _column_plan(types: tuple):
    """For L1/L2 phase, code and strength: the ordered candidate field indices in a satellite record."""
    index = {code: i for i, code in enumerate(types)}

    def candidates(preference):
        return [index[c] for c in preference if c in index]

    plan = []
    for f in range(2):
        phase = candidates(PHASE_PREFERENCE[f])
        code = candidates(CODE_PREFERENCE[f])
        strength = [index.get("S" + types[i][1:], -1) for i in phase]
        plan.append((phase, code, strength))
    return plan


class _Reader:
    """Line-by-line parser state (kept small: the hot loop is ``_satellite``)."""

    def __init__(self, path: Path, header: ObsHeader):
        self.path, self.header = path, header
        self.v3 = header.version >= 3.0
        self.plans = {s: _column_plan(t) for s, t in header.obs_types.items()}
        self.rows: list = []
        self.epochs: list = []
        self.skipped: dict = {}
        self._day_cache: dict = {}

    def fail(self, number: int, what: str):
        raise PhasefusionError(self.path, f"line {number}: {what}")

    def time_s(self, number, year, month, day, hour, minute, second):
        key = (year, month, day)
        if key not in self._day_cache:
            try:
                days = (_dt.date(year, month, day) - GPS_EPOCH.date()).days
            except ValueError:
                self.fail(number, f"impossible date {year}-{month}-{day}")
            self._day_cache[key] = days * 86_400
        return self._day_cache[key], hour * 3600 + minute * 60 + second

    def field(self, text: str, number: int, what: str) -> float:
        value = text.strip()
        if not value:
            return np.nan
        try:
            return float(value)
        except ValueError:
            self.fail(number, f"unreadable {what} {value!r}")

    def satellite(self, number, record: str, epoch: int, system: str, prn: int):
        plan = self.plans.get(system)
        if system != "G" or plan is None:
            self.skipped[system] = self.skipped.get(system, 0) + 1
            return
        row = [epoch, prn]
        for phase_idx, code_idx, strength_idx in plan:
            phase = lli = ssi = 0
            phase = np.nan
            chosen = -1
            for rank, j in enumerate(phase_idx):
                text = record[FIELD * j: FIELD * j + 14]
                if text.strip():
                    phase = self.field(text, number, f"phase in field {j + 1}")
                    flags = record[FIELD * j + 14: FIELD * j + 16]
                    lli = int(flags[0]) if flags[:1].strip() else 0
                    ssi = int(flags[1]) if flags[1:2].strip() else 0
                    chosen = rank
                    break
            code = np.nan
            for j in code_idx:
                text = record[FIELD * j: FIELD * j + 14]
                if text.strip():
                    code = self.field(text, number, f"code in field {j + 1}")
                    break
            cn0 = np.nan
            if chosen >= 0 and strength_idx[chosen] >= 0:
                j = strength_idx[chosen]
                cn0 = self.field(record[FIELD * j: FIELD * j + 14], number, f"strength in field {j + 1}")
            row += [code, phase, lli, ssi, cn0, chosen]
        self.rows.append(row)

    def epoch_record(self, number, year, month, day, hour, minute, second, flag, clock):
        day_s, sod = self.time_s(number, year, month, day, hour, minute, second)
        self.epochs.append((day_s, sod, 1 if flag == 1 else 0, clock))
        return len(self.epochs) - 1


def _int(reader, number, text, what):
    try:
        return int(text)
    except ValueError:
        reader.fail(number, f"unreadable {what} {text.strip()!r}")


def _read_v3(reader: _Reader, lines, number: int):
    for line in lines:
        number += 1
        if not line.strip():
            continue
        if line[0] != ">":
            reader.fail(number, "expected an epoch record starting with '>'")
        year, month, day = (_int(reader, number, line[a:b], "epoch date") for a, b in ((2, 6), (7, 9), (10, 12)))
        hour, minute = _int(reader, number, line[13:15], "epoch hour"), _int(reader, number, line[16:18], "epoch minute")
        second = reader.field(line[18:29], number, "epoch seconds")
        flag = _int(reader, number, line[31:32] or "0", "epoch flag")
        count = _int(reader, number, line[32:35], "satellite count")
        if flag > 1:  # events (header records follow) or cycle-slip records: not data
            for _ in range(count):
                number += 1
                if next(lines, None) is None:
                    reader.fail(number, "file ends inside an event record")
            continue
        clock = reader.field(line[41:56], number, "receiver clock offset") if len(line) > 41 else np.nan
        epoch = reader.epoch_record(number, year, month, day, hour, minute, second, flag, clock)
        for k in range(count):
            record = next(lines, None)
            number += 1
            if record is None:
                reader.fail(number, f"file ends inside the epoch of line {number - k - 1} ({count} satellites announced, {k} read)")
            system = record[0]
            prn = _int(reader, number, record[1:3], "satellite number")
            reader.satellite(number, record[3:].rstrip("\n"), epoch, system, prn)
    return number


def _v2_satellites(reader, lines, line, number, count):
    """The satellite list of a RINEX 2 epoch record (12 a line, continued in later lines)."""
    ids = []
    text = line.rstrip("\n")
    while True:
        ids += [text[32 + 3 * i: 35 + 3 * i] for i in range(12) if len(ids) + i < count]
        if len(ids) >= count:
            return ids, number
        text = next(lines, None)
        number += 1
        if text is None:
            reader.fail(number, "file ends inside a satellite list")
        text = text.rstrip("\n")


def _read_v2(reader: _Reader, lines, number: int):
    n_types = len(reader.header.obs_types["G"])
    lines_per_sat = (n_types + 4) // 5
    for line in lines:
        number += 1
        if not line.strip():
            continue
        flag = _int(reader, number, line[28:29] or "0", "epoch flag")
        count = _int(reader, number, line[29:32], "satellite count")
        if flag in (2, 3, 4, 5):
            for _ in range(count):
                number += 1
                if next(lines, None) is None:
                    reader.fail(number, "file ends inside an event record")
            continue
        year = _int(reader, number, line[1:3], "epoch year")
        year += 1900 if year >= 80 else 2000
        month, day, hour, minute = (_int(reader, number, line[a:a + 2], "epoch date") for a in (4, 7, 10, 13))
        second = reader.field(line[15:26], number, "epoch seconds")
        clock = reader.field(line[68:80], number, "receiver clock offset") if len(line.rstrip()) > 68 else np.nan
        start = number
        ids, number = _v2_satellites(reader, lines, line, number, count)
        epoch = None if flag == 6 else reader.epoch_record(start, year, month, day, hour, minute, second, flag, clock)
        for k, sat in enumerate(ids):
            parts = []
            for _ in range(lines_per_sat):
                text = next(lines, None)
                number += 1
                if text is None:
                    reader.fail(number, f"file ends inside the epoch of line {start} ({count} satellites announced, {k} read)")
                parts.append(text.rstrip("\n").ljust(80)[:80])
            if epoch is None:
                continue
            system = sat[0] if sat[0] != " " else "G"
            prn = _int(reader, number, sat[1:3], "satellite number")
            reader.satellite(number, "".join(parts), epoch, system, prn)
    return number


def read_observations(path: str | Path) -> Observations:
    """Read a RINEX 2.10-3.05 observation file's GPS observations.

    Raises:
        PhasefusionError: naming the file, and the line for a malformed record.
    """
    path = Path(path)
    header = read_obs_header(path)
    if header.time_system not in ("GPS", ""):
        raise PhasefusionError(path, f"time system {header.time_system}: only GPS time tags are supported")
    types = header.obs_types.get("G", ())
    if not any(t in types for t in PHASE_PREFERENCE[1]):
        raise PhasefusionError(path, "no L2 phase observations: dual-frequency (L1 + L2) data are needed")
    if not any(t in types for t in PHASE_PREFERENCE[0]):
        raise PhasefusionError(path, "no L1 phase observations")
    reader = _Reader(path, header)
    with _open(path) as handle:
        for _ in range(header.n_header_lines):
            next(handle)
        lines = iter(handle)
        (_read_v3 if reader.v3 else _read_v2)(reader, lines, header.n_header_lines)
    if not reader.epochs or not reader.rows:
        raise PhasefusionError(path, "no GPS observation epochs")
    return _assemble(path, header, reader)


def _assemble(path, header, reader) -> Observations:
    days = np.array([e[0] for e in reader.epochs], dtype=np.int64)
    sod = np.array([e[1] for e in reader.epochs])
    t0 = float(days[0] + np.floor(sod[0]))
    rel = (days - t0) + sod
    order = np.argsort(rel, kind="stable")
    keep = np.ones(rel.size, bool)
    keep[order[1:]] = np.diff(rel[order]) > 0  # a repeated epoch keeps its first record
    order = order[keep[order]]
    new_index = -np.ones(rel.size, int)
    new_index[order] = np.arange(order.size)
    rows = np.array(reader.rows, dtype=float)
    epoch = new_index[rows[:, 0].astype(int)]
    valid = epoch >= 0
    rows, epoch = rows[valid], epoch[valid]
    sort = np.lexsort((rows[:, 1], epoch))
    rows, epoch = rows[sort], epoch[sort]
    col = lambda k: np.column_stack([rows[:, 2 + k], rows[:, 8 + k]])  # noqa: E731 (L1, L2 of field k)
    return Observations(
        path=path, header=header, t0_s=t0, epoch_rel_s=rel[order],
        epoch_flag=np.array([reader.epochs[i][2] for i in order], dtype=int),
        clock_offset_s=np.array([reader.epochs[i][3] for i in order], dtype=float),
        epoch=epoch, prn=rows[:, 1].astype(int), code_m=col(0), phase_cycles=col(1),
        lli=col(2).astype(int), ssi=col(3).astype(int), cn0_dbhz=col(4), phase_code=col(5).astype(int),
        skipped=dict(reader.skipped),
    )
