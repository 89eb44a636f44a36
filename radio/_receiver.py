"""PRS ToA receivers: LS channel estimation on the PRS REs, de-staggered full-band CIR, detectors.

The frequency-domain receiver is exact for this setting (every delay inside the CP, the channel static
within a slot): Y = H·X + W on the PRS REs, Ĥ = Y / X, the staggered comb symbols combined into one
full-band vector, a zero-padded IFFT (oversampling ``os``) gives the CIR on a 1/(os·fs) delay grid.
The time-domain path (``time_domain_cir``) builds the OFDM waveform with its CPs, delays it through
the channel, adds noise and cross-correlates with the transmitted PRS: slow, for validation.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from ._errors import unknown_name
from ._numerology import SUBCARRIERS_PER_RB, SYMBOLS_PER_SLOT, Numerology
from ._prs import PrsConfig
from ._scenario import SPEED_OF_LIGHT

FIRST_SIDELOBE = 0.2172  # |sinc| at its first sidelobe (±1.43 samples): an amplitude threshold below it fires early


class SidelobeWarning(UserWarning):
    """An oversampled amplitude threshold below the first sinc sidelobe: it detects sidelobes, early."""


@dataclass(frozen=True, kw_only=True)
class Detector:
    """How the ToA is read off the CIR.

    Args:
        name: label.
        oversampling: zero-padding factor of the IFFT (1 = the sample grid).
        metric: ``amplitude`` (|h|) or ``power`` (|h|²) compared with ``threshold`` · its maximum.
        threshold: relative threshold of the first peak (0 < threshold <= 1).
        window: ``rect`` or ``hann`` taper of the full-band channel estimate before the IFFT.
        interpolation: ``none`` (integer index of the oversampled grid) or ``parabolic`` (vertex of the
            parabola through |h| at the peak and its neighbours).
        nominal_sigma_samples: 1-sigma range error an estimator should assume, in samples c/fs.
        weak_los_check: also detect on a Hann-tapered CIR (amplitude threshold 0.2, which sees a path
            ~14 dB below the strongest); where that finds a first path more than one sample earlier,
            take the peak of this detector's CIR next to it instead (a missed weak LOS).
    """

    name: str = "custom"
    oversampling: int = 1
    metric: str = "amplitude"
    threshold: float = 0.2
    window: str = "rect"
    interpolation: str = "none"
    nominal_sigma_samples: float = 1.0 / math.sqrt(12.0)
    weak_los_check: bool = False

    def __post_init__(self) -> None:
        if not (isinstance(self.oversampling, int) and 1 <= self.oversampling <= 64):
            raise ValueError(f"oversampling must be an integer in 1..64, got {self.oversampling!r}")
        for field_name, value, valid in (("metric", self.metric, ("amplitude", "power")),
                                         ("window", self.window, ("rect", "hann")),
                                         ("interpolation", self.interpolation, ("none", "parabolic"))):
            if value not in valid:
                raise ValueError(f"detector {field_name} must be one of {valid}, got {value!r}")
        if not 0 < self.threshold <= 1:
            raise ValueError(f"threshold must be in (0, 1], got {self.threshold!r}")
        if not self.nominal_sigma_samples > 0:
            raise ValueError(f"nominal_sigma_samples must be > 0, got {self.nominal_sigma_samples!r}")
        if self.sidelobe_trap:
            warnings.warn(f"detector {self.name!r}: an amplitude threshold of {self.threshold} with "
                          f"{self.oversampling}x oversampling and no taper sits below the first sinc sidelobe "
                          f"({FIRST_SIDELOBE}); it fires about 1.4 samples early. Use metric='power' or "
                          "window='hann'.", SidelobeWarning, stacklevel=3)

    @property
    def sidelobe_trap(self) -> bool:
        """True if the threshold can fire on the first sidelobe of the LOS peak."""
        amplitude_thr = self.threshold if self.metric == "amplitude" else math.sqrt(self.threshold)
        return self.oversampling > 1 and self.window == "rect" and amplitude_thr < FIRST_SIDELOBE


DETECTORS: dict[str, Detector] = {
    d.name: d
    for d in (
        Detector(name="paper", oversampling=1, metric="amplitude", threshold=0.2, window="rect",
                 interpolation="none"),
        Detector(name="refined", oversampling=8, metric="power", threshold=0.2, window="rect",
                 interpolation="parabolic", nominal_sigma_samples=0.05),
        Detector(name="tapered", oversampling=8, metric="amplitude", threshold=0.2, window="hann",
                 interpolation="parabolic", nominal_sigma_samples=0.08),
        Detector(name="robust", oversampling=8, metric="power", threshold=0.2, window="rect",
                 interpolation="parabolic", nominal_sigma_samples=0.05, weak_los_check=True),
    )
}
"""Named detectors. ``paper``: the study's receiver (first peak >= 0.2·max on the sample grid).
``refined``: 8x oversampled, power threshold (safe from sidelobes), parabolic interpolation.
``tapered``: Hann taper + amplitude threshold, which still catches an LOS ~14 dB below the strongest
path (the power threshold misses one weaker than ~7 dB), at twice the main-lobe width.
``robust``: ``refined``, with the tapered CIR as a check for a missed weak LOS."""

WEAK_LOS_PROBE = Detector(name="weak-los-probe", oversampling=8, metric="amplitude", threshold=0.2, window="hann",
                          interpolation="none")


def get_detector(detector: str | Detector) -> Detector:
    """The detector called ``detector`` (or ``detector`` itself)."""
    if isinstance(detector, Detector):
        return detector
    try:
        return DETECTORS[detector]
    except KeyError:
        raise unknown_name("detector", detector, DETECTORS) from None


@dataclass(frozen=True)
class Detection:
    """Detector output for M CIRs.

    Args:
        delay_s: (M,) estimated ToA [s].
        peak_index: (M,) index of the detected peak on the oversampled grid (negative: before 0).
        first_to_max: (M,) amplitude of the detected peak over the largest amplitude in the window.
        snr_db: (M,) estimated per-RE SNR of the strongest path, from the CIR peak and noise floor [dB].
    """

    delay_s: np.ndarray
    peak_index: np.ndarray
    first_to_max: np.ndarray
    snr_db: np.ndarray


def crlb_range_m(prs: PrsConfig, numerology: Numerology, snr_db: float | np.ndarray) -> float | np.ndarray:
    """Single-path AWGN Cramér-Rao bound on the range of one PRS occasion: c / (2π·β·√(2·E/N0)) [m].

    β is the RMS bandwidth of the PRS subcarriers and E/N0 = (number of PRS REs) · (SNR per RE).
    """
    k = np.arange(prs.n_subcarriers) * numerology.scs_hz
    beta = float(np.std(k))
    n_re = prs.n_subcarriers * prs.n_symbols // prs.comb_size
    e_n0 = n_re * 10.0 ** (np.asarray(snr_db, dtype=float) / 10.0)
    return SPEED_OF_LIGHT / (2.0 * np.pi * beta * np.sqrt(2.0 * e_n0))


def subcarrier_frequencies(prs: PrsConfig, numerology: Numerology) -> np.ndarray:
    """(12·n_rb,) baseband frequencies of the PRS subcarriers, (k - K_grid/2)·SCS [Hz]."""
    k = SUBCARRIERS_PER_RB * prs.rb_offset + np.arange(prs.n_subcarriers)
    return (k - SUBCARRIERS_PER_RB * prs.grid_rb // 2) * numerology.scs_hz


def frequency_response(delays_s: np.ndarray, gains: np.ndarray, f0_hz: float, df_hz: float, n: int,
                       block: int = 64) -> np.ndarray:
    """(M, n) H(f0 + i·df) = Σ_p g_p exp(-j2π (f0 + i·df) τ_p) for M path sets (M, P).

    Uses exp(-j2π(f0 + (a·block + b)·df)τ) = exp(-j2π(f0 + a·block·df)τ)·exp(-j2π b·df·τ): a batched
    (M, n/block, P) x (M, P, block) product instead of M·n·P complex exponentials.
    """
    delays_s = np.atleast_2d(delays_s)
    gains = np.atleast_2d(gains)
    n_a = -(-n // block)
    a = f0_hz + np.arange(n_a) * block * df_hz
    outer = np.exp(-2j * np.pi * a[None, :, None] * delays_s[:, None, :]) * gains[:, None, :]  # (M, n_a, P)
    inner = np.exp(-2j * np.pi * (np.arange(block) * df_hz)[None, None, :] * delays_s[:, :, None])  # (M, P, b)
    return (outer @ inner).reshape(len(delays_s), n_a * block)[:, :n]


def ls_full_band(h: np.ndarray, prs: PrsConfig, x: np.ndarray, noise_var: np.ndarray,
                 rng: np.random.Generator) -> np.ndarray:
    """Simulate Y = H·X + W on the PRS REs, LS-estimate and de-stagger into one full-band vector.

    Args:
        h: (M, 12·n_rb) true channel on the PRS subcarriers.
        x: (M, L, 12·n_rb/K_comb) transmitted PRS symbols (per ToA: its BS's sequence).
        noise_var: (M,) complex noise variance per RE.
        rng: noise source.

    Returns:
        (M, 12·n_rb) channel estimate, each subcarrier averaged over the symbols that carry it.
    """
    k = prs.subcarriers() - SUBCARRIERS_PER_RB * prs.rb_offset  # (L, n_per)
    y = h[:, k] * x
    scale = np.sqrt(np.asarray(noise_var, dtype=float) / 2.0)[:, None, None]
    y = y + scale * (rng.standard_normal(y.shape) + 1j * rng.standard_normal(y.shape))
    est = y * np.conj(x) / np.abs(x) ** 2  # LS per RE
    out = np.zeros(h.shape, dtype=complex)
    counts = np.zeros(h.shape[1])
    for i in range(prs.n_symbols):
        out[:, k[i]] += est[:, i]
        counts[k[i]] += 1
    return out / counts


def cir(h_full: np.ndarray, prs: PrsConfig, numerology: Numerology, detector: Detector) -> np.ndarray:
    """(M, N_FFT·os) CIR from full-band estimates (M, 12·n_rb), scaled so a unit path peaks at 1."""
    n = numerology.fft_size * detector.oversampling
    kk = (SUBCARRIERS_PER_RB * prs.rb_offset + np.arange(prs.n_subcarriers)
          - SUBCARRIERS_PER_RB * prs.grid_rb // 2) % n
    w = _taper(prs.n_subcarriers, detector.window)
    spec = np.zeros((len(h_full), n), dtype=complex)
    spec[:, kk] = h_full * w
    return np.fft.ifft(spec, axis=1) * (n / np.sum(w))


def _taper(n: int, window: str) -> np.ndarray:
    return np.ones(n) if window == "rect" else np.hanning(n + 2)[1:-1]


def detect(c: np.ndarray, numerology: Numerology, detector: Detector, max_delay_s: float,
           n_re: int, pre_samples: int = 4, noise_var_scale: float = 1.0) -> Detection:
    """Find the first peak of CIRs ``c`` (M, N_FFT·os) on the grid 1/(os·fs) within [-pre, max_delay].

    Args:
        n_re: PRS REs that formed the CIR (for the SNR estimate).
        pre_samples: how many samples before delay 0 are searched (sidelobes of an LOS near 0).
        noise_var_scale: ratio mean(w)²/mean(w²) of the taper (1 for rect), for the SNR estimate.
    """
    os_ = detector.oversampling
    n = c.shape[1]
    fs = numerology.sample_rate_hz
    n_max = math.ceil(max_delay_s * fs * os_)
    lags = np.arange(-pre_samples * os_ - 1, n_max + 2)
    amp = np.abs(c[:, lags % n])  # (M, W) with one guard sample each side
    metric = amp if detector.metric == "amplitude" else amp ** 2
    inner = metric[:, 1:-1]
    peak_val = inner.max(axis=1)
    is_peak = (inner >= detector.threshold * peak_val[:, None]) & (inner >= metric[:, :-2]) & (inner >= metric[:, 2:])
    first = np.argmax(is_peak, axis=1)
    rows = np.arange(len(c))
    idx = lags[1:-1][first]
    frac = np.zeros(len(c))
    if detector.interpolation == "parabolic":
        frac = _parabola_vertex(amp[rows, first], amp[rows, first + 1], amp[rows, first + 2])
    delay = (idx + frac) / (fs * os_)
    amp_inner = amp[:, 1:-1]
    first_to_max = amp_inner[rows, first] / amp_inner.max(axis=1)
    # noise floor: delays beyond the search window up to the wrap-around before it
    lo, hi = n_max + 8 * os_ + 1, n - (pre_samples + 8) * os_
    floor = np.mean(np.abs(c[:, lo:hi]) ** 2, axis=1) if hi > lo + 16 else np.full(len(c), np.nan)
    snr = amp_inner.max(axis=1) ** 2 / floor / n_re / noise_var_scale
    with np.errstate(divide="ignore"):
        snr_db = 10.0 * np.log10(snr)
    return Detection(delay, idx, first_to_max, snr_db)


def _parabola_vertex(a0: np.ndarray, a1: np.ndarray, a2: np.ndarray) -> np.ndarray:
    """Offset of the vertex of the parabola through (-1, a0), (0, a1), (1, a2); 0 where it is not a maximum."""
    den = a0 - 2.0 * a1 + a2
    return np.where(den < 0, 0.5 * (a0 - a2) / np.where(den < 0, den, -1.0), 0.0)


def weak_los_fallback(c: np.ndarray, main: Detection, probe: Detection, numerology: Numerology,
                      detector: Detector) -> Detection:
    """Where ``probe`` (tapered CIR) found a first path over one sample before ``main``, re-pick on ``c``.

    The new peak is the largest |c| within one sample of the probe's delay, parabolically interpolated.
    """
    os_ = detector.oversampling
    fs = numerology.sample_rate_hz
    earlier = probe.delay_s < main.delay_s - 1.0 / fs
    if not np.any(earlier):
        return main
    rows = np.flatnonzero(earlier)
    centre = np.round(probe.delay_s[rows] * fs * os_).astype(int)
    offsets = np.arange(-os_ - 1, os_ + 2)
    lags = centre[:, None] + offsets[None, :]
    amp = np.abs(c[rows[:, None], lags % c.shape[1]])
    best = 1 + np.argmax(amp[:, 1:-1], axis=1)
    r = np.arange(len(rows))
    frac = _parabola_vertex(amp[r, best - 1], amp[r, best], amp[r, best + 1])
    idx = main.peak_index.copy()
    delay, ratio = main.delay_s.copy(), main.first_to_max.copy()
    idx[rows] = lags[r, best]
    delay[rows] = (lags[r, best] + frac) / (fs * os_)
    ratio[rows] = probe.first_to_max[rows]
    return Detection(delay, idx, ratio, main.snr_db)


def noise_var_scale(prs: PrsConfig, detector: Detector) -> float:
    """mean(w)² / mean(w²) of the detector's taper over the PRS subcarriers (1 for rect)."""
    w = _taper(prs.n_subcarriers, detector.window)
    return float(np.mean(w) ** 2 / np.mean(w ** 2))


def ofdm_waveform(grid: np.ndarray, numerology: Numerology, slot: int = 0) -> np.ndarray:
    """Time-domain slot (CP + symbol for each of 14 symbols) from a (K_grid, 14) resource grid.

    Subcarrier k sits at baseband (k - K_grid/2)·SCS; each symbol uses an orthonormal IFFT, so a
    unit-power RE keeps unit energy (per-RE SNR = 1 / time-domain noise variance).
    """
    n = numerology.fft_size
    k_grid = grid.shape[0]
    if k_grid > n:
        raise ValueError(f"a grid of {k_grid} subcarriers does not fit an FFT of {n}")
    bins = (np.arange(k_grid) - k_grid // 2) % n
    parts = []
    for sym, cp in zip(range(SYMBOLS_PER_SLOT), numerology.cp_lengths(slot), strict=True):
        spec = np.zeros(n, dtype=complex)
        spec[bins] = grid[:, sym]
        body = np.fft.ifft(spec, norm="ortho")
        parts += [body[-cp:], body]
    return np.concatenate(parts)


def time_domain_cir(delays_s: np.ndarray, gains: np.ndarray, prs: PrsConfig, numerology: Numerology,
                    sequence_id: int, slot: int, snr_db: float, oversampling: int,
                    rng: np.random.Generator) -> tuple[np.ndarray, int]:
    """Full-waveform reference: the slot waveform through the channel, AWGN, cross-correlation with the PRS.

    Args:
        delays_s, gains: (P,) paths of one link (gains normalised to unit total power by the caller).
        snr_db: per-RE SNR (noise variance 1/SNR per time sample of the orthonormal waveform).
        oversampling: zero-padding of the correlation spectrum.

    Returns:
        (correlation over lags on the grid 1/(os·fs) scaled so a unit path peaks at 1, number of PRS REs).
    """
    s = ofdm_waveform(prs.grid(sequence_id, slot), numerology, slot)
    fs = numerology.sample_rate_hz
    pad = int(2 ** math.ceil(math.log2(len(s) + numerology.long_cp_samples + 1)))
    spec_s = np.fft.fft(s, pad)
    f = np.fft.fftfreq(pad, 1.0 / fs)
    response = np.exp(-2j * np.pi * np.outer(f, delays_s)) @ gains
    r = np.fft.ifft(spec_s * response)
    sigma = math.sqrt(10.0 ** (-snr_db / 10.0) / 2.0)
    r = r + sigma * (rng.standard_normal(pad) + 1j * rng.standard_normal(pad))
    # correlation c[d] = Σ_n r[n + d]·conj(s[n]), evaluated as an oversampled (zero-padded) spectrum product
    prod = np.fft.fft(r) * np.conj(spec_s)
    big = np.zeros(pad * oversampling, dtype=complex)
    half = pad // 2
    big[:half] = prod[:half]
    big[-half:] = prod[-half:]
    n_re = prs.n_subcarriers * prs.n_symbols // prs.comb_size
    corr = np.fft.ifft(big) * oversampling / n_re
    return corr, n_re
