"""Downlink positioning reference signal (DL-PRS), TS 38.211 §5.2.1 and §7.4.1.7, TS 38.214 §5.1.6.5.

The PRS of one base station on one occasion is a comb of QPSK symbols on ``n_symbols`` consecutive
OFDM symbols of one slot. Subcarrier k counts from Point A (k = 0); with ``rb_offset`` R the PRS
starts at k = 12·R and the sequence index m at 12·R / K_comb, so the first 2·(12/K_comb)·R bits of
each symbol's Gold sequence are skipped.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ._numerology import MAX_RB, SUBCARRIERS_PER_RB, SYMBOLS_PER_SLOT

GOLD_NC = 1600
ALLOWED_SYMBOLS = {2: (2, 4, 6, 12), 4: (4, 12), 6: (6, 12), 12: (12,)}
"""Allowed numbers of PRS symbols L_PRS per comb size K_comb (TS 38.211 §7.4.1.7.3)."""

K_PRIME = {
    2: (0, 1, 0, 1, 0, 1, 0, 1, 0, 1, 0, 1),
    4: (0, 2, 1, 3, 0, 2, 1, 3, 0, 2, 1, 3),
    6: (0, 3, 1, 4, 2, 5, 0, 3, 1, 4, 2, 5),
    12: (0, 6, 3, 9, 1, 7, 4, 10, 2, 8, 5, 11),
}
"""Frequency offset k' versus the symbol number l - l_start within the PRS (TS 38.211 Table 7.4.1.7.3-1)."""

PERIODICITY_SLOTS = (4, 5, 8, 10, 16, 20, 32, 40, 64, 80, 160, 320, 640, 1280, 2560, 5120, 10240)
"""Legal PRS periodicities at 15 kHz [slots]; multiply by 2^µ (TS 38.214 §5.1.6.5)."""

SPEC_RB_RANGE = (24, 272)
_X1_CACHED = 16384  # x1 does not depend on c_init: one cached run serves every short sequence


def _m_sequence(init: int, taps: tuple[int, ...], length: int) -> np.ndarray:
    """x(n+31) = Σ_taps x(n+tap) mod 2 with x(0..30) from the bits of ``init``; ``length`` terms."""
    x = np.zeros(length + 31, dtype=np.uint8)
    x[:31] = (init >> np.arange(31)) & 1
    n = 0
    block = 31 - max(taps)  # terms n..n+block-1 only need terms that exist already
    while n < length:
        stop = min(n + block, length)
        acc = np.zeros(stop - n, dtype=np.uint8)
        for tap in taps:
            acc ^= x[n + tap:stop + tap]
        x[n + 31:stop + 31] = acc
        n = stop
    return x[:length]


@lru_cache(maxsize=1)
def _x1(length: int) -> np.ndarray:
    return _m_sequence(1, (0, 3), length)


def gold_sequence(c_init: int, length: int) -> np.ndarray:
    """The length-31 Gold sequence c(0..length-1) of TS 38.211 §5.2.1 as uint8 bits.

    x1 starts with x1(0) = 1, x1(1..30) = 0; x2 with the bits of ``c_init``; N_C = 1600.
    """
    if not 0 <= c_init < 2 ** 31:
        raise ValueError(f"c_init must be in 0..2^31-1, got {c_init!r}")
    if length < 0:
        raise ValueError(f"length must be >= 0, got {length!r}")
    n = GOLD_NC + length
    x1 = _x1(_X1_CACHED) if n <= _X1_CACHED else _m_sequence(1, (0, 3), n)
    x2 = _m_sequence(c_init, (0, 1, 2, 3), n)
    return x1[GOLD_NC:n] ^ x2[GOLD_NC:n]


def qpsk(bits: np.ndarray) -> np.ndarray:
    """r(m) = ((1 - 2c(2m)) + j(1 - 2c(2m+1))) / √2."""
    b = np.asarray(bits, dtype=float).reshape(-1, 2)
    return ((1.0 - 2.0 * b[:, 0]) + 1j * (1.0 - 2.0 * b[:, 1])) / np.sqrt(2.0)


def prs_c_init(sequence_id: int, slot: int, symbol: int) -> int:
    """PRS scrambling init for dl-PRS-SequenceId n_ID, slot n_s,f of the frame and symbol l of the slot."""
    if not 0 <= sequence_id < 4096:
        raise ValueError(f"PRS sequence_id must be in 0..4095, got {sequence_id!r}")
    if not 0 <= symbol < SYMBOLS_PER_SLOT:
        raise ValueError(f"symbol must be in 0..13, got {symbol!r}")
    if slot < 0:
        raise ValueError(f"slot must be >= 0, got {slot!r}")
    lo = sequence_id % 1024
    value = 2 ** 22 * (sequence_id // 1024) + 2 ** 10 * (SYMBOLS_PER_SLOT * slot + symbol + 1) * (2 * lo + 1) + lo
    return value % 2 ** 31


@dataclass(frozen=True, kw_only=True)
class PrsConfig:
    """One DL-PRS resource (the same for every BS; each BS has its own sequence ID and slot).

    Args:
        comb_size: K_comb, 2, 4, 6 or 12.
        n_symbols: L_PRS, allowed per comb (2: 2/4/6/12; 4: 4/12; 6: 6/12; 12: 12).
        start_symbol: l_start, first PRS symbol in the slot (l_start + L_PRS <= 14).
        n_rb: PRS bandwidth [RB]; the spec allows 24..272 in steps of 4.
        rb_offset: first RB of the PRS counted from Point A.
        re_offset: dl-PRS-ReOffset k_offset, 0..K_comb-1.
        allow_275_rb: accept 275 RB as MATLAB's toolbox does (the paper's grids); off means spec only.
        power_boost_db: β of the PRS REs [dB].
    """

    comb_size: int = 6
    n_symbols: int = 6
    start_symbol: int = 0
    n_rb: int = 275
    rb_offset: int = 0
    re_offset: int = 0
    allow_275_rb: bool = True
    power_boost_db: float = 0.0

    def __post_init__(self) -> None:
        if self.comb_size not in ALLOWED_SYMBOLS:
            raise ValueError(f"comb_size must be one of {sorted(ALLOWED_SYMBOLS)}, got {self.comb_size!r}")
        allowed = ALLOWED_SYMBOLS[self.comb_size]
        if self.n_symbols not in allowed:
            raise ValueError(f"comb {self.comb_size} allows n_symbols in {allowed}, got {self.n_symbols!r}")
        if not 0 <= self.start_symbol or self.start_symbol + self.n_symbols > SYMBOLS_PER_SLOT:
            raise ValueError(f"start_symbol {self.start_symbol!r} + n_symbols {self.n_symbols} must fit the "
                             f"{SYMBOLS_PER_SLOT} symbols of a slot")
        lo, hi = SPEC_RB_RANGE
        spec_ok = lo <= self.n_rb <= hi and self.n_rb % 4 == 0
        if not spec_ok and not (self.allow_275_rb and self.n_rb == MAX_RB):
            hint = " (275 RB needs allow_275_rb=True)" if self.n_rb == MAX_RB else ""
            raise ValueError(f"PRS n_rb must be {lo}..{hi} in steps of 4{hint}, got {self.n_rb!r}")
        if not 0 <= self.rb_offset or self.rb_offset + self.n_rb > MAX_RB:
            raise ValueError(f"rb_offset {self.rb_offset!r} + n_rb {self.n_rb} must be within the {MAX_RB} RB "
                             "of a carrier")
        if not 0 <= self.re_offset < self.comb_size:
            raise ValueError(f"re_offset must be in 0..{self.comb_size - 1}, got {self.re_offset!r}")

    @property
    def n_subcarriers(self) -> int:
        """Subcarriers the PRS spans (12 · n_rb)."""
        return SUBCARRIERS_PER_RB * self.n_rb

    @property
    def grid_rb(self) -> int:
        """RBs of the carrier grid from Point A to the end of the PRS."""
        return self.rb_offset + self.n_rb

    @property
    def symbols(self) -> np.ndarray:
        """(L,) symbol numbers l in the slot that carry PRS."""
        return self.start_symbol + np.arange(self.n_symbols)

    def subcarriers(self) -> np.ndarray:
        """(L, n_subcarriers / K_comb) subcarrier indices k (from Point A) of the PRS REs per symbol."""
        per_symbol = self.n_subcarriers // self.comb_size
        m = self.rb_offset * SUBCARRIERS_PER_RB // self.comb_size + np.arange(per_symbol)
        kp = np.array(K_PRIME[self.comb_size][:self.n_symbols])
        return m[None, :] * self.comb_size + ((self.re_offset + kp[:, None]) % self.comb_size)

    def sequence(self, sequence_id: int, slot: int) -> np.ndarray:
        """(L, n_subcarriers / K_comb) complex PRS symbols β·r(m) per PRS symbol for one BS and slot."""
        return _prs_symbols(self, sequence_id, slot)

    def grid(self, sequence_id: int, slot: int) -> np.ndarray:
        """(12 · grid_rb, 14) resource grid of one slot holding only this PRS (zeros elsewhere)."""
        grid = np.zeros((SUBCARRIERS_PER_RB * self.grid_rb, SYMBOLS_PER_SLOT), dtype=complex)
        k = self.subcarriers()
        seq = self.sequence(sequence_id, slot)
        for i, sym in enumerate(self.symbols):
            grid[k[i], sym] = seq[i]
        return grid


@lru_cache(maxsize=512)
def _prs_symbols(config: PrsConfig, sequence_id: int, slot: int) -> np.ndarray:
    per_symbol = config.n_subcarriers // config.comb_size
    skip = 2 * config.rb_offset * SUBCARRIERS_PER_RB // config.comb_size
    beta = 10.0 ** (config.power_boost_db / 20.0)
    out = np.empty((config.n_symbols, per_symbol), dtype=complex)
    for i, sym in enumerate(config.symbols):
        bits = gold_sequence(prs_c_init(sequence_id, slot, int(sym)), skip + 2 * per_symbol)
        out[i] = beta * qpsk(bits[skip:])
    out.setflags(write=False)
    return out


def legal_periodicities_slots(mu: int) -> tuple[int, ...]:
    """Legal PRS periodicities at numerology µ [slots]: 2^µ · {4, 5, 8, ..., 10240}."""
    return tuple(p * 2 ** mu for p in PERIODICITY_SLOTS)


def prs_occasions(t_start: float, t_end: float, scs_hz: float, periodicity_slots: int,
                  slot_offset: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Times [s] and slot-in-frame indices of the PRS occasions of a legal periodicity in [t_start, t_end].

    Slots are counted from a frame boundary at ``t_start``; the occasions are the slots
    n = slot_offset + i·periodicity_slots (TS 38.214 §5.1.6.5 with one PRS resource set).
    """
    mu = round(np.log2(scs_hz / 15e3))
    legal = legal_periodicities_slots(mu)
    if periodicity_slots not in legal:
        raise ValueError(f"PRS periodicity {periodicity_slots!r} slots is not legal at {scs_hz / 1e3:g} kHz SCS; "
                         f"legal: {legal}")
    if not 0 <= slot_offset < periodicity_slots:
        raise ValueError(f"slot_offset must be in 0..{periodicity_slots - 1}, got {slot_offset!r}")
    slot_s = 1e-3 / 2 ** mu
    n_max = int(np.floor((t_end - t_start) / slot_s + 1e-9))
    slots = np.arange(slot_offset, n_max + 1, periodicity_slots)
    return t_start + slots * slot_s, slots % (10 * 2 ** mu)
