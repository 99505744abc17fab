"""The zero-phase low-pass filter and its derivatives that a recorded signal is read through
(identification's regressors, a recorded trajectory's x_d, ẋ_d, ẍ_d)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]


def lowpass_derivatives(x: F64, fs: float, fc: float, orders: Sequence[int]) -> list[F64]:
    """L[d^k x / dt^k] for each k of ``orders``, columns of ``x`` (N, m) filtered alike:
    |H(f)|² = 1/(1 + (f/f_c)^8), zero phase, on the mirror-extended signal (period 2N)."""
    x = np.asarray(x, dtype=float)
    one = x.ndim == 1
    if one:
        x = x[:, None]
    n = x.shape[0]
    ext = np.concatenate([x, x[::-1]], axis=0)
    X = np.fft.rfft(ext, axis=0)
    f = np.fft.rfftfreq(2 * n, d=1.0 / fs)
    H = 1.0 / np.sqrt(1.0 + (f / fc) ** 8)
    w = 2j * np.pi * f
    out = []
    for k in orders:
        D = H * w**k if k else H
        if k % 2 == 1:
            D = D.copy()
            D[-1] = 0.0 if (2 * n) % 2 == 0 else D[-1]  # the Nyquist bin of an odd derivative
        y = np.fft.irfft(X * D[:, None], n=2 * n, axis=0)[:n]
        out.append(y[:, 0] if one else y)
    return out
