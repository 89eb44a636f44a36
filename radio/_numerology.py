"""5G NR OFDM numerology (TS 38.211 §4.2, §4.3, §5.3.1) for 15-120 kHz subcarrier spacing, normal CP.

All lengths are in samples of the OFDM sample rate fs = N_FFT · SCS. With T_c = 1/(480 kHz · 4096)
and κ = 64: the useful symbol is 2048κ·2^-µ·T_c (= N_FFT samples), the normal CP 144κ·2^-µ·T_c, and
the first symbol of each half-subframe (l = 0 and l = 7·2^µ of the subframe) gets 16κ·T_c more.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

SUBCARRIERS_PER_RB = 12
SYMBOLS_PER_SLOT = 14
SUBFRAME_S = 1e-3
FRAME_S = 10e-3
MAX_RB = 275
_T_C_HZ = 480e3 * 4096  # 1 / T_c
_KAPPA = 64


@dataclass(frozen=True)
class Numerology:
    """The OFDM numerology of one subcarrier spacing.

    Args:
        scs_hz: subcarrier spacing, 15e3 · 2^µ for µ = 0..3 [Hz].
        fft_size: FFT length N_FFT, a power of two from 128 to 4096 (the paper's grids use 4096).
    """

    scs_hz: float
    fft_size: int = 4096

    def __post_init__(self) -> None:
        mu = math.log2(self.scs_hz / 15e3) if self.scs_hz > 0 else -1.0
        if mu not in (0.0, 1.0, 2.0, 3.0):
            raise ValueError(f"scs_hz must be 15e3, 30e3, 60e3 or 120e3 Hz (µ = 0..3), got {self.scs_hz!r}")
        n = self.fft_size
        if not isinstance(n, int | np.integer) or n < 128 or n > 4096 or n & (n - 1):
            raise ValueError(f"fft_size must be a power of two in 128..4096, got {n!r}")

    @property
    def mu(self) -> int:
        """Numerology index µ (SCS = 15 kHz · 2^µ)."""
        return round(math.log2(self.scs_hz / 15e3))

    @property
    def sample_rate_hz(self) -> float:
        """fs = N_FFT · SCS [Hz]."""
        return self.fft_size * self.scs_hz

    def _tc_to_samples(self, n_tc: float) -> int:
        samples = n_tc * self.sample_rate_hz / _T_C_HZ
        if abs(samples - round(samples)) > 1e-9:
            raise ValueError(f"{n_tc} T_c is not a whole number of samples at fs = {self.sample_rate_hz:g} Hz")
        return round(samples)

    @property
    def cp_samples(self) -> int:
        """Normal cyclic prefix, 144κ·2^-µ·T_c [samples] (288 at N_FFT 4096)."""
        return self._tc_to_samples(144 * _KAPPA * 2.0 ** -self.mu)

    @property
    def long_cp_samples(self) -> int:
        """Cyclic prefix of the first symbol of each half-subframe, (144κ·2^-µ + 16κ)·T_c [samples]."""
        return self.cp_samples + self._tc_to_samples(16 * _KAPPA)

    @property
    def slots_per_subframe(self) -> int:
        return 2 ** self.mu

    @property
    def slots_per_frame(self) -> int:
        return 10 * 2 ** self.mu

    @property
    def slot_s(self) -> float:
        """Slot duration [s]."""
        return SUBFRAME_S / 2 ** self.mu

    @property
    def symbols_per_half_subframe(self) -> int:
        return 7 * 2 ** self.mu

    @property
    def samples_per_half_subframe(self) -> int:
        """Samples in 0.5 ms (61 440 at 30 kHz, N_FFT 4096)."""
        return round(0.5e-3 * self.sample_rate_hz)

    def cp_lengths(self, slot: int = 0) -> np.ndarray:
        """(14,) CP lengths of the symbols of slot ``slot`` (counted in the frame) [samples]."""
        first = SYMBOLS_PER_SLOT * (slot % self.slots_per_subframe)  # symbol index in the subframe
        l_sf = first + np.arange(SYMBOLS_PER_SLOT)
        return np.where(l_sf % self.symbols_per_half_subframe == 0, self.long_cp_samples, self.cp_samples)

    def symbol_starts(self, slot: int = 0) -> np.ndarray:
        """(14,) sample offsets of each symbol's CP start from the start of the slot [samples]."""
        lengths = self.cp_lengths(slot) + self.fft_size
        return np.concatenate(([0], np.cumsum(lengths)[:-1]))

    def slot_samples(self, slot: int = 0) -> int:
        """Samples in slot ``slot``."""
        return int(np.sum(self.cp_lengths(slot)) + SYMBOLS_PER_SLOT * self.fft_size)

    def occupied_bandwidth_hz(self, n_rb: int) -> float:
        """Bandwidth of ``n_rb`` resource blocks, 12 · n_rb · SCS [Hz]."""
        if not 1 <= n_rb <= MAX_RB:
            raise ValueError(f"n_rb must be in 1..{MAX_RB}, got {n_rb!r}")
        if SUBCARRIERS_PER_RB * n_rb > self.fft_size:
            raise ValueError(f"{n_rb} RB ({SUBCARRIERS_PER_RB * n_rb} subcarriers) do not fit an FFT of "
                             f"{self.fft_size}; use a larger fft_size")
        return SUBCARRIERS_PER_RB * n_rb * self.scs_hz
