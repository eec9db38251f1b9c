"""Band-limited white measurement noise, as Simulink's Band-Limited White Noise block.

A zero-mean Gaussian sequence held for ``sample_time``, with variance ``power / sample_time``
(the block's convention: ``power`` is the height of the power spectral density, rad^2 s).
The paper gives no noise power (spec section 1). The default 1e-15 rad^2 s at 1e-4 s gives a
standard deviation of 3.2e-6 rad (0.00018 deg), about the quantisation noise of a 19-bit absolute
encoder (2 pi / 2^19 / sqrt 12 = 3.5e-6 rad). At 1e-13 (a 16-bit encoder) the paper's C4 with
the full analytic dx3d diverges: see the README's noise study.

:func:`quantise` models an absolute encoder of B bits over one turn
(``plant.noise.quantisation_bits``): the measured angle, noise included, rounded to the nearest
multiple of 2 pi / 2^B. One compiled function, used by the offline engine's loop and by the
``sim`` driver, so both paths agree.
"""

from __future__ import annotations

import math

import numpy as np

from ehs_control.core.jit import njit

__all__ = [
    "NoiseSource",
    "NoiseStream",
    "band_limited_white_noise",
    "quantisation_step",
    "quantise",
]


@njit(cache=True)
def quantisation_step(bits: int) -> float:
    """Resolution [rad] of an absolute encoder of ``bits`` bits over one turn: 2 pi / 2^bits."""
    return 2.0 * math.pi / 2.0**bits


@njit(cache=True)
def quantise(y: float, bits: int) -> float:
    """``y`` [rad] rounded to the nearest multiple of 2 pi / 2^bits (ties upwards); ``bits`` <= 0:
    ``y`` unchanged. Applied to the angle after the noise is added."""
    if bits <= 0:
        return y
    step = quantisation_step(bits)
    return step * math.floor(y / step + 0.5)


def band_limited_white_noise(
    n_ticks: int, period: float, power: float, sample_time: float, seed: int
) -> np.ndarray:
    """Noise value [rad] for each of ``n_ticks`` control ticks of length ``period`` [s]."""
    return NoiseStream(period, power, sample_time, seed).take(0, n_ticks)


class NoiseStream:
    """The same noise as :func:`band_limited_white_noise`, tick range by tick range in order
    (a long run need not hold all of it): the Gaussian samples are drawn as far as needed."""

    def __init__(self, period: float, power: float, sample_time: float, seed: int) -> None:
        self.period, self.sample_time = float(period), float(sample_time)
        self.std = math.sqrt(power / sample_time)
        self.rng = np.random.Generator(np.random.PCG64(seed))
        self._first = 0  # sample index of _samples[0]
        self._samples = np.zeros(0)

    def take(self, k0: int, k1: int) -> np.ndarray:
        """Noise [rad] of ticks k0 <= k < k1 (k0 no earlier than the previous call's k0)."""
        if k1 <= k0:
            return np.zeros(0)
        idx = np.floor(np.arange(k0, k1) * self.period / self.sample_time + 1e-9).astype(np.int64)
        have = self._first + self._samples.size
        if idx[-1] >= have:
            more = self.rng.normal(0.0, self.std, int(idx[-1]) + 1 - have)
            self._samples = np.concatenate((self._samples, more))
        keep = int(idx[0]) - self._first  # drop what no later call can ask for
        if keep > 0:
            self._samples = self._samples[keep:]
            self._first += keep
        return self._samples[idx - self._first]


class NoiseSource:
    """Noise for a run of known length, indexed by control tick (what the plant node uses).

    ``enabled = False`` gives exact zeros, so noise-off runs are bit-identical to noise-free ones.
    """

    def __init__(
        self,
        enabled: bool,
        power: float,
        sample_time: float,
        seed: int,
        period: float,
        n_ticks: int,
    ) -> None:
        self.values = (
            band_limited_white_noise(n_ticks, period, power, sample_time, seed)
            if enabled and power > 0
            else np.zeros(max(n_ticks, 0))
        )

    def at_tick(self, k: int) -> float:
        """Noise added to the measurement taken at tick ``k`` (0 past the prepared horizon)."""
        return float(self.values[k]) if 0 <= k < self.values.size else 0.0
