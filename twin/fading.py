"""Temporal fading of the radio twin's SNR samples (Sec. 5.1, Table 4): a stationary AR(1) process
in dB per point and AP over the samples of a campaign minute, and the expected sample-std factor of
such a series. No geometry: `twin.rf` (the propagation model and campaigns), `twin.rfdata` and
`twin.replay` draw it.
"""

from __future__ import annotations

import math

import numpy as np


def fading_db(
    shape: tuple[int, ...], n_samples: int, std_db: float | np.ndarray, rho: float, rng: np.random.Generator
) -> np.ndarray:
    """Zero-mean temporal fading (shape..., n_samples): stationary AR(1) in dB.

    A static receiver in a static room sees only slow, tiny SNR wander (Table 4: ~0.05 dB over one
    minute). `std_db` (scalar or broadcastable to `shape`) is the stationary standard deviation;
    the expected per-point sample std over n_samples is slightly lower because the samples are
    correlated (`expected_sample_std_factor`).
    """
    std = np.broadcast_to(np.asarray(std_db, dtype=float), shape)[..., None]
    innov = rng.standard_normal((*shape, n_samples))  # draw order: the sample axis fastest
    # The recursion runs time-major on a contiguous copy (10x faster than strided steps); the
    # arithmetic per element is the same, so the values are bit-identical to the plain loop.
    series = np.ascontiguousarray(np.moveaxis(innov, -1, 0))
    del innov
    scale = math.sqrt(1.0 - rho * rho)
    for k in range(1, n_samples):
        step = series[k]
        step *= scale
        step += rho * series[k - 1]
    out = np.ascontiguousarray(np.moveaxis(series, 0, -1))  # C order, as callers reduce over it
    out *= std
    return out


def expected_sample_std_factor(n_samples: int, rho: float) -> float:
    """E[sample variance] / variance for an AR(1) series of n samples, square-rooted."""
    n = n_samples
    k = np.arange(1, n)
    # Var of the sample mean of an AR(1): sigma^2/n * (1 + 2 sum (1 - k/n) rho^k)
    var_mean = (1.0 + 2.0 * np.sum((1.0 - k / n) * rho**k)) / n
    return math.sqrt(max(n / (n - 1) * (1.0 - var_mean), 0.0))
