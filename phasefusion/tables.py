"""Solution and truth tables: the columns of docs/design.md's tables, Parquet or CSV, validated.

A truth table has ``TRUTH_COLUMNS``; a solution adds one standard deviation ``sd_<column>`` for each
quantity and a ``status`` per sample (RTKLIB's Q flag in words):

- ``fixed``: integer ambiguities fixed at the latest GNSS epoch,
- ``float``: carrier phase used with float ambiguities,
- ``coast``: no GNSS since the last epoch beyond the normal interval (accelerometers only),
- ``init``: before the first fix; the estimate is not yet trustworthy.

``speed_kmh`` is the horizontal ground speed 3.6·√(v_e² + v_n²).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd

from .atomic import atomic_path
from .errors import PhasefusionError
from .model import ACC, COV_VE_VN, POS, VEL
from .rules import KMH_PER_MPS

QUANTITY_COLUMNS = (
    "e_m", "n_m", "u_m", "ve_mps", "vn_mps", "vu_mps", "ae_mps2", "an_mps2", "au_mps2", "speed_kmh",
)
TRUTH_COLUMNS = ("gps_time_s",) + QUANTITY_COLUMNS
SD_COLUMNS = tuple(f"sd_{c}" for c in QUANTITY_COLUMNS)
SOLUTION_COLUMNS = TRUTH_COLUMNS + SD_COLUMNS + ("status",)
STATUS_VALUES = ("fixed", "float", "coast", "init")
# the speed's σ near a standstill (``horizontal_speed``): chosen on Monte Carlo draws for the honest
# k = 2 coverage at a true standstill with the least overshoot a few σ above it
SPEED_CROSS_GAIN = 2.0
SPEED_CROSS_SCALE = 2.0


def horizontal_speed(v_enu_mps, P_vel=None):
    """Horizontal speed ŝ = |v̂_h| (m/s) and, given the velocity covariance (n, 3, 3), its σ.

    Far above its σ the speed's error is the velocity's along the direction of motion u:
    σ_∥² = uᵀ P_en u. Near a standstill it is not: |v̂| cannot be negative, and at a true standstill
    it is Rayleigh-distributed, so σ_∥ alone understates its error. The error across the track,
    σ_⊥² = tr P_en − σ_∥², then adds its second-order part,

        σ_s² = σ_∥² + SPEED_CROSS_GAIN σ_⊥² / (1 + ŝ² / (SPEED_CROSS_SCALE σ_⊥²)),

    which fades below 1 % of σ_⊥² beyond ŝ ≈ 20 σ_⊥ (its coverage: ``tests/test_tables.py``). At
    ŝ = 0 exactly the direction is undefined; u is taken along the minor axis, the larger limit.
    """
    v = np.atleast_2d(np.asarray(v_enu_mps, float))
    speed = np.hypot(v[:, 0], v[:, 1])
    if P_vel is None:
        return speed, None
    P = np.asarray(P_vel, float)[:, :2, :2]
    still = ~(speed > 1e-9)
    u = np.empty((speed.size, 2))
    u[~still] = v[~still, :2] / speed[~still, None]
    if np.any(still):
        u[still] = np.linalg.eigh(P[still])[1][:, :, 0]
    along = np.einsum("ni,nij,nj->n", u, P, u)
    across = np.maximum(np.einsum("nii->n", P) - along, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        second = np.where(across > 0, SPEED_CROSS_GAIN * across / (1.0 + speed**2 / (SPEED_CROSS_SCALE * across)), 0.0)
    return speed, np.sqrt(np.maximum(along, 0.0) + second)


def solution_table(gps_time_s, x, P, status, consider_m2=None) -> pd.DataFrame:
    """Build a solution table from states and covariances.

    Args:
        gps_time_s: (n,) sample times, GPS seconds.
        x: (n, k) states in the order of ``phasefusion.model`` (k ≥ 9).
        P: (n, k, k) their covariances, or (n, 13) marginals: the 12 variances and cov(v_e, v_n).
        status: (n,) status words, or one word for all samples.
        consider_m2: (n, 3) variance added to the positions' (e, n, u), from errors the states do not
            model (``Preprocessed.consider_variance_m2``); None: none.
    """
    t = np.asarray(gps_time_s, float)
    x = np.asarray(x, float)
    P = np.asarray(P, float)
    if P.ndim == 2:  # marginals: rebuild the horizontal velocity block for the speed's σ
        variances = P[:, :ACC.stop]
        P_vel = np.zeros((P.shape[0], 3, 3))
        P_vel[:, 0, 0], P_vel[:, 1, 1], P_vel[:, 2, 2] = (P[:, VEL.start + i] for i in range(3))
        P_vel[:, 0, 1] = P_vel[:, 1, 0] = P[:, COV_VE_VN]
    else:
        variances = np.einsum("nii->ni", P[:, :ACC.stop, :ACC.stop])
        P_vel = P[:, VEL, VEL]
    if consider_m2 is not None:
        variances = variances.copy()
        variances[:, POS] += np.asarray(consider_m2, float)
    sd = np.sqrt(np.maximum(variances, 0.0))
    speed, sd_speed = horizontal_speed(x[:, VEL], P_vel)
    values = np.column_stack([x[:, POS], x[:, VEL], x[:, ACC], KMH_PER_MPS * speed])
    sds = np.column_stack([sd, KMH_PER_MPS * sd_speed])
    table = pd.DataFrame({"gps_time_s": t})
    for i, name in enumerate(QUANTITY_COLUMNS):
        table[name] = values[:, i]
    for i, name in enumerate(SD_COLUMNS):
        table[name] = sds[:, i]
    table["status"] = pd.Categorical(np.broadcast_to(status, t.shape), categories=STATUS_VALUES)
    return table


def _format_of(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix in (".parquet", ".pq"):
        return "parquet"
    if suffix == ".csv":
        return "csv"
    raise PhasefusionError(path, f"unknown table format {suffix!r}: use .parquet or .csv")


def finite_column(table: pd.DataFrame, name: str, source) -> np.ndarray:
    """A table column as float64, with an error naming the first row that is not a finite number."""
    values = pd.to_numeric(table[name], errors="coerce").to_numpy(float)
    bad = ~np.isfinite(values)
    if np.any(bad):
        raise PhasefusionError(
            source, f"column {name}: non-numeric, NaN or infinite value at row {int(np.argmax(bad)) + 1}"
        )
    return values


def validate_table(table: pd.DataFrame, source, kind: str) -> pd.DataFrame:
    """Check columns, finiteness and time order of a 'truth' or 'solution' table; return it typed."""
    required = {"truth": TRUTH_COLUMNS, "solution": SOLUTION_COLUMNS}[kind]
    missing = [c for c in required if c not in table.columns]
    if missing:
        raise PhasefusionError(source, f"{kind} table lacks columns {', '.join(missing)}")
    numeric = [c for c in required if c != "status"]
    out = pd.DataFrame(index=range(len(table)))
    for name in numeric:
        out[name] = finite_column(table, name, source)
    if len(out) == 0:
        raise PhasefusionError(source, f"{kind} table has no rows")
    dt = np.diff(out["gps_time_s"].to_numpy())
    if np.any(dt <= 0):
        row = int(np.argmax(dt <= 0)) + 2
        raise PhasefusionError(source, f"gps_time_s not strictly increasing at row {row}")
    if kind == "solution":
        for name in SD_COLUMNS:
            if np.any(out[name].to_numpy() < 0):
                raise PhasefusionError(source, f"column {name}: negative standard deviation")
        status = table["status"].astype(str).to_numpy()
        unknown = sorted(set(status) - set(STATUS_VALUES))
        if unknown:
            raise PhasefusionError(source, f"unknown status values {unknown}")
        out["status"] = pd.Categorical(status, categories=STATUS_VALUES)
    return out


def write_table(table: pd.DataFrame, path: str | os.PathLike, kind: str = "solution") -> Path:
    """Validate and write a table (Parquet or CSV by the file's suffix), atomically."""
    path = Path(path)
    fmt = _format_of(path)
    table = validate_table(table, path, kind)
    if not path.parent.is_dir():
        raise PhasefusionError(path, "output folder does not exist")
    with atomic_path(path) as tmp:
        if fmt == "parquet":
            table.to_parquet(tmp, index=False)
        else:
            table.to_csv(tmp, index=False)
    return path


def read_table(path: str | os.PathLike, kind: str = "solution") -> pd.DataFrame:
    """Read and validate a truth or solution table."""
    path = Path(path)
    fmt = _format_of(path)
    if not path.is_file():
        raise PhasefusionError(path, "file not found")
    try:
        table = pd.read_parquet(path) if fmt == "parquet" else pd.read_csv(path)
    except Exception as exc:  # the readers raise many types for a corrupt file
        raise PhasefusionError(path, f"unreadable {fmt} file ({type(exc).__name__}: {exc})") from None
    return validate_table(table, path, kind)
