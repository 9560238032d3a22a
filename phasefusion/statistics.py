"""Statistics of correlated series that the identification and the evaluation share.

Samples at 1 kHz, or a smoothed velocity at a standstill, are anything but independent: how many
independent samples a series holds is its length over its integrated autocorrelation time.
"""

from __future__ import annotations

import numpy as np

SOKAL_WINDOW_C = 5.0  # Sokal's window constant for the integrated autocorrelation time


def integrated_autocorrelation_time(x: np.ndarray, c: float = SOKAL_WINDOW_C) -> float:
    """τ_int = 1 + 2 Σ_{k=1..W} ρ(k) of a series, in samples, with Sokal's automatic window W.

    Args:
        x: (n,) the series.
        c: window constant: W is the first lag with W ≥ c τ(W).

    Returns:
        τ_int in [1, n]; 1 for a constant series (nothing to correlate), n for a series shorter
        than about four windows (its correlation cannot be told from a trend). The estimate's own
        relative standard error is about √(2(2W + 1)/n): a band built on it is approximate.
    """
    x = np.asarray(x, float) - np.mean(x)
    n = x.size
    spectrum = np.fft.rfft(x, 2 * n)
    acov = np.fft.irfft(spectrum * np.conj(spectrum), 2 * n)[:n]
    if n < 2 or acov[0] <= 0:
        return 1.0
    rho = acov / acov[0]
    tau = 2.0 * np.cumsum(rho) - 1.0  # τ(W) = 1 + 2 Σ_{k=1..W} ρ(k)
    windowed = np.flatnonzero(np.arange(n) >= c * tau)
    W = windowed[0] if windowed.size else n - 1
    # removing the sample mean lowers every ρ̂(k) by about τ/n: undo it over the 2W + 1 lags summed
    shrink = 1.0 - (2 * W + 1) / n
    return float(np.clip(tau[W] / shrink if shrink > 0.5 else n, 1.0, n))
