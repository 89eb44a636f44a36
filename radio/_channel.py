"""Multipath channels along a trajectory: a container, a stored-channel (QuaDRiGa .npz) reader and a
spatially consistent geometry-based stochastic generator for the paper's three scenarios.

Every channel is a set of paths per link (BS) and epoch: absolute delay τ [s] and complex coefficient
g (amplitude, path loss included). The frequency response at a baseband offset f from the carrier is
H(f) = Σ_p g_p · exp(-j2π f τ_p) (QuaDRiGa's convention).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._errors import unknown_name
from ._files import NPZ_READ_ERRORS
from ._scenario import SPEED_OF_LIGHT


class ChannelFileError(ValueError):
    """A stored-channel file that is missing, malformed or does not fit the run."""


@dataclass(frozen=True)
class MultipathChannels:
    """Paths of K links over N epochs (P = the most paths of any link; unused entries have g = 0).

    Args:
        t: (N,) epoch times [s].
        p_bs_W: (K, 3) transmitter positions [m].
        p_rx_W: (N, 3) receiver antenna positions [m].
        delays_s: (K, N, P) absolute path delays [s]; path 0 is the direct (LOS) path.
        gains: (K, N, P) complex path coefficients [amplitude].
        carrier_hz: carrier frequency [Hz].
        name: where the channels came from.
        channel_model: the channel model a stored file says it holds (e.g. ``mmMAGIC_Indoor_LOS``), "" if unknown.
    """

    t: np.ndarray
    p_bs_W: np.ndarray
    p_rx_W: np.ndarray
    delays_s: np.ndarray
    gains: np.ndarray
    carrier_hz: float
    name: str = ""
    channel_model: str = ""

    def __post_init__(self) -> None:
        k, n = len(self.p_bs_W), len(self.t)
        if self.p_rx_W.shape != (n, 3) or self.p_bs_W.shape != (k, 3):
            raise ValueError(f"p_rx_W must be ({n}, 3) and p_bs_W ({k}, 3); got {self.p_rx_W.shape}, "
                             f"{self.p_bs_W.shape}")
        if self.delays_s.ndim != 3 or self.delays_s.shape[:2] != (k, n) or self.gains.shape != self.delays_s.shape:
            raise ValueError(f"delays_s and gains must both be ({k}, {n}, P); got {self.delays_s.shape}, "
                             f"{self.gains.shape}")

    @property
    def n_links(self) -> int:
        return len(self.p_bs_W)

    @property
    def los_range_m(self) -> np.ndarray:
        """(K, N) geometric distance BS - receiver [m] (the true range)."""
        return np.linalg.norm(self.p_rx_W[None, :, :] - self.p_bs_W[:, None, :], axis=2)

    @property
    def power(self) -> np.ndarray:
        """(K, N) Σ_p |g_p|² (wideband channel power gain)."""
        return np.sum(np.abs(self.gains) ** 2, axis=2)

    def select(self, links: slice | np.ndarray | list[int] | None = None,
               epochs: slice | np.ndarray | None = None) -> MultipathChannels:
        """A subset of links and/or epochs."""
        li = slice(None) if links is None else links
        ei = slice(None) if epochs is None else epochs
        return MultipathChannels(self.t[ei], self.p_bs_W[li], self.p_rx_W[ei], self.delays_s[li][:, ei],
                                 self.gains[li][:, ei], self.carrier_hz, self.name, self.channel_model)

    def delay_spread_s(self) -> np.ndarray:
        """(K, N) RMS delay spread of the paths, power-weighted [s]."""
        w = np.abs(self.gains) ** 2
        w = w / np.sum(w, axis=2, keepdims=True)
        tau = self.delays_s - self.delays_s[:, :, :1]
        mean = np.sum(w * tau, axis=2)
        return np.sqrt(np.maximum(np.sum(w * tau ** 2, axis=2) - mean ** 2, 0.0))

    def k_factor_db(self) -> np.ndarray:
        """(K, N) realised Ricean K-factor |g_0|² / Σ_{p>=1} |g_p|² [dB]."""
        p = np.abs(self.gains) ** 2
        return 10.0 * np.log10(p[:, :, 0] / np.sum(p[:, :, 1:], axis=2))


_QUADRIGA_KEYS = ("t_s", "p_rx_W", "p_bs_W", "delays_s", "gains", "n_paths", "fc_hz")
_QUADRIGA_NDIM = {"t_s": 1, "p_rx_W": 2, "p_bs_W": 2, "delays_s": 3, "gains": 3, "n_paths": 2, "fc_hz": 0}


def load_quadriga(path: str | os.PathLike, t0_ns: int | None = None) -> MultipathChannels:
    """Read stored channel impulse responses (the ``<SEQUENCE>/<SCENARIO>.npz`` format of QuaDRiGa runs).

    Args:
        path: the .npz file.
        t0_ns: dataset-clock time of t = 0 [ns]; the epochs become (t_ns - t0_ns)·1e-9 s, on the clock of
            a trajectory loaded from the same dataset (None: the file's absolute t_s).

    Raises:
        ChannelFileError: missing file, missing arrays, inconsistent shapes, non-finite valid paths, or
            a first path that is not the earliest.
    """
    path = Path(path)
    if not path.is_file():
        raise ChannelFileError(f"{path}: no such channel file; expected a .npz with arrays "
                               f"{', '.join(_QUADRIGA_KEYS)}")
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in _QUADRIGA_KEYS if k not in z.files]
            if missing:
                raise ChannelFileError(f"{path}: missing arrays {missing}; found {sorted(z.files)}")
            data = {k: z[k] for k in z.files}
    except NPZ_READ_ERRORS as exc:
        if isinstance(exc, ChannelFileError):
            raise
        raise ChannelFileError(f"{path}: not a readable .npz channel file ({exc or type(exc).__name__}); expected "
                               f"a .npz with arrays {', '.join(_QUADRIGA_KEYS)}") from None
    for key, ndim in _QUADRIGA_NDIM.items():
        array = data[key]
        kind = "complex" if key == "gains" else "real"
        shape_ok = array.size == 1 if key == "fc_hz" else array.ndim == ndim
        if array.dtype.kind not in ("iufc" if key == "gains" else "iuf") or not shape_ok:
            raise ChannelFileError(f"{path}: {key} must be a {ndim}-D {kind} array, got {array.ndim}-D {array.dtype}")
    t = np.asarray(data["t_s"], dtype=float)
    if t0_ns is not None:
        if "t_ns" not in data or data["t_ns"].shape != t.shape or data["t_ns"].dtype.kind not in "iu":
            raise ChannelFileError(f"{path}: no integer t_ns array beside t_s, needed to put the epochs on the "
                                   "dataset clock")
        t = (np.asarray(data["t_ns"], dtype=np.int64) - np.int64(t0_ns)) * 1e-9
    delays = np.asarray(data["delays_s"], dtype=float)
    gains = np.asarray(data["gains"]).astype(complex)
    n_paths = np.asarray(data["n_paths"])
    k, n = len(data["p_bs_W"]), len(t)
    if (delays.shape[:2] != (k, n) or gains.shape != delays.shape or n_paths.shape != (k, n)
            or data["p_rx_W"].shape != (n, 3) or data["p_bs_W"].shape[1:] != (3,)):
        raise ChannelFileError(f"{path}: delays_s {delays.shape}, gains {gains.shape}, n_paths {n_paths.shape}, "
                               f"p_rx_W {data['p_rx_W'].shape}, p_bs_W {data['p_bs_W'].shape} do not fit {k} BS x "
                               f"{n} epochs")
    if not (np.all(n_paths >= 1) and np.all(n_paths <= delays.shape[2])):
        raise ChannelFileError(f"{path}: n_paths must be 1..{delays.shape[2]} (the paths stored) at every epoch")
    fc_hz = float(data["fc_hz"].reshape(-1)[0])
    if not 1e8 <= fc_hz <= 3e11:  # (NaN fails too)
        raise ChannelFileError(f"{path}: fc_hz {fc_hz:g} is not a carrier in 0.1-300 GHz")
    valid = np.arange(delays.shape[2])[None, None, :] < n_paths[:, :, None]
    if not (np.all(np.isfinite(delays[valid])) and np.all(np.isfinite(gains[valid]))):
        raise ChannelFileError(f"{path}: NaN/inf among the valid paths (n_paths)")
    for key in ("p_rx_W", "p_bs_W"):
        if not np.all(np.isfinite(np.asarray(data[key], float))):
            raise ChannelFileError(f"{path}: NaN/inf in {key} (the receiver track / BS positions must be finite)")
    delays = np.where(valid, delays, delays[:, :, :1])
    gains = np.where(valid, gains, 0.0)
    if np.any(delays < delays[:, :, :1] - 1e-15):
        raise ChannelFileError(f"{path}: a path arrives before path 0; path 0 must be the direct path")
    if np.any(np.diff(t) <= 0):
        raise ChannelFileError(f"{path}: epoch times t_s are not increasing")
    name = f"{data.get('sequence', path.parent.name)}/{data.get('scenario', path.stem)}"
    return MultipathChannels(t, np.asarray(data["p_bs_W"], float), np.asarray(data["p_rx_W"], float),
                             delays, gains, fc_hz, str(name), str(data.get("scenario", "")))


@dataclass(frozen=True, kw_only=True)
class ChannelParameters:
    """Large- and small-scale parameters of one scenario (TR 38.901 / QuaDRiGa parameter tables).

    Each large-scale parameter is X = µ0 + µ_f·log10(ω + f_GHz) + µ_h·log10(h_BS); spreads likewise
    σ0 + σ_f·log10(ω + f_GHz).

    Args:
        name: scenario short name.
        omega: ω in the frequency dependence.
        lgds: (µ0, µ_f, µ_h) of log10(delay spread / s).
        lgds_sigma: (σ0, σ_f) of log10(DS).
        k_db: (µ0, µ_f, µ_h) of the Ricean K-factor [dB].
        k_sigma_db: (σ0, σ_f) of K [dB].
        n_clusters: clusters including the one carrying the LOS (NLOS clusters = n_clusters - 1).
        n_rays: rays (sub-paths) per cluster.
        delay_scaling: r_τ.
        cluster_shadowing_db: ζ, per-cluster shadowing std [dB].
        cluster_ds_s: intra-cluster delay spread [s]; 0 = the rays of a cluster share its delay.
        resolve_rays: keep every ray as its own path (else the rays of a (sub-)cluster are summed
            coherently at each epoch into one path at their mean delay).
        split_strongest: split the two strongest clusters into three sub-clusters at delay offsets
            0, 1.28, 2.56 × cluster_ds_s (TR 38.901 §7.5 step 11).
        pathloss: (A, B, C) of PL = A·log10(d/m) + B + C·log10(f_GHz) [dB].
        shadow_fading_db: shadow-fading std [dB].
        rho_ds_k: correlation of log DS and K.
        angle_spread_deg: std of a ray's direction about its cluster's [deg].
    """

    name: str
    omega: float
    lgds: tuple[float, float, float]
    lgds_sigma: tuple[float, float]
    k_db: tuple[float, float, float]
    k_sigma_db: tuple[float, float]
    n_clusters: int
    n_rays: int
    delay_scaling: float
    cluster_shadowing_db: float
    cluster_ds_s: float
    resolve_rays: bool
    split_strongest: bool
    pathloss: tuple[float, float, float]
    shadow_fading_db: float
    rho_ds_k: float
    angle_spread_deg: float = 10.0

    def _lf(self, carrier_hz: float) -> float:
        return math.log10(self.omega + carrier_hz / 1e9)

    def delay_spread_median_s(self, carrier_hz: float, h_bs_m: float) -> float:
        """Median RMS delay spread 10^µ_lgDS [s]."""
        a, b, c = self.lgds
        return 10.0 ** (a + b * self._lf(carrier_hz) + c * math.log10(max(h_bs_m, 1.0)))

    def k_factor_median_db(self, carrier_hz: float, h_bs_m: float) -> float:
        """Median Ricean K-factor µ_K [dB]."""
        a, b, c = self.k_db
        return a + b * self._lf(carrier_hz) + c * math.log10(max(h_bs_m, 1.0))

    def pathloss_db(self, distance_m: np.ndarray, carrier_hz: float) -> np.ndarray:
        """Path loss at 3D distance ``distance_m`` [dB] (distances below 1 m are taken as 1 m)."""
        a, b, c = self.pathloss
        return a * np.log10(np.maximum(distance_m, 1.0)) + b + c * math.log10(carrier_hz / 1e9)


CHANNEL_PARAMETERS: dict[str, ChannelParameters] = {
    p.name: p
    for p in (
        ChannelParameters(name="industrial", omega=0.0, lgds=(-8.3, 1.26, 0.49), lgds_sigma=(0.09, 0.07),
                          k_db=(7.8, -7.3, -7.7), k_sigma_db=(1.8, 2.6), n_clusters=25, n_rays=20,
                          delay_scaling=2.7, cluster_shadowing_db=4.0, cluster_ds_s=0.0, resolve_rays=False,
                          split_strongest=False, pathloss=(18.3, 36.3, 19.5), shadow_fading_db=3.0,
                          rho_ds_k=-0.7),
        ChannelParameters(name="3gpp", omega=1.0, lgds=(-7.692, -0.01, 0.0), lgds_sigma=(0.18, 0.0),
                          k_db=(7.0, 0.0, 0.0), k_sigma_db=(4.0, 0.0), n_clusters=15, n_rays=20,
                          delay_scaling=3.6, cluster_shadowing_db=6.0, cluster_ds_s=3.91e-9, resolve_rays=False,
                          split_strongest=True, pathloss=(17.3, 32.4, 20.0), shadow_fading_db=3.0,
                          rho_ds_k=-0.5),
        ChannelParameters(name="mmmagic", omega=1.0, lgds=(-7.75, -0.13, 0.0), lgds_sigma=(-0.08, 0.09),
                          k_db=(4.9, 5.0, 0.0), k_sigma_db=(2.3, 1.8), n_clusters=5, n_rays=10,
                          delay_scaling=4.7, cluster_shadowing_db=6.4, cluster_ds_s=8.88e-9, resolve_rays=True,
                          split_strongest=False, pathloss=(13.8, 33.6, 20.3), shadow_fading_db=3.0,
                          rho_ds_k=-0.5),
    )
}
"""Parameters per scenario short name. Shadow-fading stds of the industrial and mmMAGIC sets are not in
our tables; they take the 3 dB of TR 38.901 InH-LOS (it only matters in link-budget SNR mode)."""

NLOS_DELAY_SPREAD = {
    "3gpp": ((-7.173, -0.28, 0.0), (0.055, 0.10)),
    "mmmagic": ((-7.173, -0.28, 0.0), (0.055, 0.10)),
}
"""The lg-delay-spread (µ, σ) of an obstructed link, TR 38.901 Table 7.5-6 InH-NLOS (the 3gpp set is InH; mmMAGIC
publishes no NLOS set in our references and takes InH-NLOS at its carrier). ``industrial`` keeps its QuaDRiGa LOS
set shifted by the InF NLOS − LOS median difference of 38.901 (+0.065 decades at V/S = 4 m: 55.2 vs 52.7 ns)."""
INF_NLOS_LGDS_SHIFT = 0.065


def nlos_parameters(params: ChannelParameters) -> ChannelParameters:
    """The parameter set an obstructed link of this scenario is drawn from (see ``NLOS_DELAY_SPREAD``)."""
    from dataclasses import replace

    if params.name in NLOS_DELAY_SPREAD:
        lgds, sigma = NLOS_DELAY_SPREAD[params.name]
        return replace(params, name=f"{params.name}-nlos", lgds=lgds, lgds_sigma=sigma)
    a, b, c = params.lgds
    return replace(params, name=f"{params.name}-nlos", lgds=(a + INF_NLOS_LGDS_SHIFT, b, c))


@dataclass(frozen=True, kw_only=True)
class Blockage:
    """LOS blockage episodes: a two-state Markov chain per link, sampled at the channel epochs.

    Args:
        rate_per_s: mean number of episodes starting per second of clear LOS.
        mean_duration_s: mean length of an episode [s].
        attenuation_db: extra loss of the direct path while blocked [dB].
    """

    rate_per_s: float = 0.05
    mean_duration_s: float = 1.0
    attenuation_db: float = 20.0

    def __post_init__(self) -> None:
        if not (self.rate_per_s >= 0 and self.mean_duration_s > 0 and self.attenuation_db >= 0):
            raise ValueError("Blockage needs rate_per_s >= 0, mean_duration_s > 0 and attenuation_db >= 0; "
                             f"got {self.rate_per_s!r}, {self.mean_duration_s!r}, {self.attenuation_db!r}")

    def sample(self, t: np.ndarray, n_links: int, rng: np.random.Generator) -> np.ndarray:
        """(n_links, N) bool: LOS blocked at each epoch."""
        dt = np.diff(t, prepend=t[0])
        p_start = 1.0 - np.exp(-self.rate_per_s * dt)
        p_end = 1.0 - np.exp(-dt / self.mean_duration_s)
        u = rng.uniform(size=(n_links, len(t)))
        blocked = np.zeros((n_links, len(t)), dtype=bool)
        state = np.zeros(n_links, dtype=bool)
        for i in range(len(t)):
            state = np.where(state, u[:, i] >= p_end[i], u[:, i] < p_start[i])
            blocked[:, i] = state
        return blocked


@dataclass(frozen=True, kw_only=True)
class ChannelModel:
    """Spatially consistent geometry-based stochastic channels for one scenario.

    Per link, once per run: large-scale parameters (DS and K correlated, SF), NLOS cluster delays
    τ_n = -r_τ·DS·ln(U) and powers exp(-τ_n(r_τ-1)/(r_τ·DS))·10^(-Z_n/10), ray directions, and one
    scatterer per ray placed so that its path BS -> scatterer -> receiver has the ray's delay at the
    first epoch. The excess delays are scaled so the RMS delay spread equals the drawn DS and the LOS
    takes K/(K+1) of the power. At every epoch each path length is recomputed from the geometry
    (carrier phase included), so errors evolve smoothly with the motion and the small-scale fading of
    summed rays is spatially consistent. Cluster powers do not evolve along the track, and the
    large-scale parameters stay fixed (the room is smaller than their decorrelation distances).

    Args:
        scenario: ``industrial``, ``3gpp`` or ``mmmagic`` (or explicit ``parameters``).
        carrier_hz: carrier frequency [Hz] (default: the scenario's).
        parameters: override the scenario's parameter table.
        blockage: optional LOS blockage episodes.
    """

    scenario: str = "mmmagic"
    carrier_hz: float | None = None
    parameters: ChannelParameters | None = None
    blockage: Blockage | None = None
    _params: ChannelParameters = field(init=False, repr=False)

    def __post_init__(self) -> None:
        from ._scenario import get_scenario

        params = self.parameters
        if params is None:
            if self.scenario not in CHANNEL_PARAMETERS:
                raise unknown_name("channel scenario", self.scenario, CHANNEL_PARAMETERS)
            params = CHANNEL_PARAMETERS[self.scenario]
        object.__setattr__(self, "_params", params)
        if self.carrier_hz is None:
            object.__setattr__(self, "carrier_hz", get_scenario(self.scenario).carrier_hz)
        if not self.carrier_hz > 0:
            raise ValueError(f"carrier_hz must be > 0, got {self.carrier_hz!r}")

    @property
    def params(self) -> ChannelParameters:
        return self._params

    def generate(self, t: np.ndarray, p_rx_W: np.ndarray, p_bs_W: np.ndarray,
                 rng: np.random.Generator, loss_db: np.ndarray | None = None) -> MultipathChannels:
        """Channels from every BS to the receiver positions ``p_rx_W`` (N, 3) at times ``t`` (N,).

        ``loss_db`` (N, K): the obstacles' penetration loss of each link (see ``ChannelRealization.channels``).
        """
        t = np.asarray(t, dtype=float)
        p_rx_W = np.asarray(p_rx_W, dtype=float)
        if p_rx_W.shape != (len(t), 3) or len(t) == 0:
            raise ValueError(f"p_rx_W must have shape ({len(t)}, 3) with N >= 1, got {p_rx_W.shape}")
        return self.realize(p_bs_W, p_rx_W[0], rng, t, nlos=loss_db is not None).channels(t, p_rx_W, loss_db)

    def realize(self, p_bs_W: np.ndarray, p0_W: np.ndarray, rng: np.random.Generator,
                t_grid: np.ndarray | None = None, nlos: bool = False) -> ChannelRealization:
        """Draw one run's links (large-scale parameters, clusters, scatterers placed for a receiver at
        ``p0_W``) and, with a blockage model, its episodes on the epochs ``t_grid``; evaluate them later at
        any receiver position with ``ChannelRealization.channels`` (a closed loop learns its track as it flies).

        ``nlos``: also draw each link's obstructed counterpart from the scenario's NLOS set (``nlos_parameters``),
        used at the epochs where an obstacle blocks the link (drawn after everything else, so a site without
        obstacles gets the same channels as before).
        """
        p_bs_W = np.asarray(p_bs_W, dtype=float).reshape(-1, 3)
        p0_W = np.asarray(p0_W, dtype=float)
        links = [self._draw_link(p_bs, p0_W, rng) for p_bs in p_bs_W]
        blocked = None
        if self.blockage is not None:
            if t_grid is None:
                raise ValueError("a channel model with blockage needs the epochs (t_grid) to sample the episodes on")
            t_grid = np.asarray(t_grid, dtype=float)
            blocked = self.blockage.sample(t_grid, len(p_bs_W), rng)
        obstructed = None
        if nlos:
            prm = nlos_parameters(self.params)
            obstructed = [self._draw_link(p_bs, p0_W, rng, prm) for p_bs in p_bs_W]
        return ChannelRealization(self, p_bs_W.copy(), links, None if blocked is None else t_grid, blocked,
                                  obstructed)

    def _draw_link(self, p_bs: np.ndarray, p0: np.ndarray, rng: np.random.Generator,
                   prm: ChannelParameters | None = None) -> _Link:
        prm = prm or self.params
        fc, h_bs = float(self.carrier_hz), float(p_bs[2])
        lf = prm._lf(fc)
        x_ds, x_2 = rng.standard_normal(2)
        x_k = prm.rho_ds_k * x_ds + math.sqrt(1.0 - prm.rho_ds_k ** 2) * x_2
        ds = prm.delay_spread_median_s(fc, h_bs) * 10.0 ** ((prm.lgds_sigma[0] + prm.lgds_sigma[1] * lf) * x_ds)
        k_lin = 10.0 ** ((prm.k_factor_median_db(fc, h_bs) + (prm.k_sigma_db[0] + prm.k_sigma_db[1] * lf) * x_k) / 10)
        sf_db = prm.shadow_fading_db * rng.standard_normal()

        n_nlos, r_tau = prm.n_clusters - 1, prm.delay_scaling
        tau = np.sort(-r_tau * ds * np.log(1.0 - rng.uniform(size=n_nlos)))  # 1 - U lies in (0, 1]
        power = np.exp(-tau * (r_tau - 1.0) / (r_tau * ds)) * 10.0 ** (-prm.cluster_shadowing_db
                                                                         * rng.standard_normal(n_nlos) / 10.0)
        power /= power.sum()
        # (excess delay, power, ray indices) of every path the rays are grouped into
        ray_tau, ray_pow, groups = [], [], []
        strongest = set(np.argsort(power)[-2:]) if prm.split_strongest else set()
        for n in range(n_nlos):
            if prm.resolve_rays:
                offsets = prm.cluster_ds_s * rng.standard_exponential(prm.n_rays)
                parts = [(float(off), 1) for off in offsets]
            elif n in strongest:
                parts = [(0.0, 10), (1.28 * prm.cluster_ds_s, 6), (2.56 * prm.cluster_ds_s, 4)]
            else:
                parts = [(0.0, prm.n_rays)]
            for offset, n_rays in parts:
                first = len(ray_tau)
                ray_tau += [tau[n] + offset] * n_rays
                ray_pow += [power[n] * n_rays / prm.n_rays / n_rays] * n_rays
                groups.append(np.arange(first, first + n_rays))
        ray_tau, ray_pow = np.array(ray_tau), np.array(ray_pow) / (1.0 + k_lin)
        los_pow = k_lin / (1.0 + k_lin)
        ray_tau *= ds / _rms_delay_spread(np.append(ray_tau, 0.0), np.append(ray_pow, los_pow))

        # one scatterer per ray: direction from the receiver, range so that the path has the ray's delay
        n_rays = len(ray_tau)
        u_cluster = _unit(rng.standard_normal((len(groups), 3)))
        u = np.empty((n_rays, 3))
        for g, members in enumerate(groups):
            u[members] = u_cluster[g]
        u = _unit(u + math.radians(prm.angle_spread_deg) * rng.standard_normal((n_rays, 3)))
        d = p_bs - p0
        big_l = np.linalg.norm(d) + SPEED_OF_LIGHT * np.maximum(ray_tau, 1e-12)
        r = (big_l ** 2 - d @ d) / (2.0 * (big_l - u @ d))
        scatterers = p0 + r[:, None] * u
        ray_amp = np.sqrt(ray_pow) * np.exp(2j * np.pi * rng.uniform(size=n_rays))
        return _Link(scatterers, ray_amp, groups, math.sqrt(los_pow), sf_db)


@dataclass(frozen=True)
class ChannelRealization:
    """One run's drawn channels (see ``ChannelModel.realize``), evaluated at receiver positions on demand."""

    model: ChannelModel
    p_bs_W: np.ndarray
    links: list
    t_grid: np.ndarray | None
    blocked: np.ndarray | None  # (n_links, len(t_grid)) LOS blocked, or None
    obstructed: list | None = None  # each link's NLOS counterpart (realize(nlos=True)), or None

    def channels(self, t: np.ndarray, p_rx_W: np.ndarray, loss_db: np.ndarray | None = None) -> MultipathChannels:
        """Channels from every BS to ``p_rx_W`` (N, 3) at times ``t`` (N,); with blockage, ``t`` must lie on
        the realization's epochs.

        ``loss_db`` (N, K): the obstacles' penetration loss of each link [dB] (``Deployment.loss_db``). Where it
        is > 0 the link's NLOS counterpart is used and its direct path is attenuated by it (removed where inf).
        """
        m, p_bs_W, links = self.model, self.p_bs_W, self.links
        t = np.atleast_1d(np.asarray(t, dtype=float))
        p_rx_W = np.asarray(p_rx_W, dtype=float).reshape(-1, 3)
        if p_rx_W.shape != (len(t), 3) or len(t) == 0:
            raise ValueError(f"p_rx_W must have shape ({len(t)}, 3) with N >= 1, got {p_rx_W.shape}")
        blocked = None
        if self.blocked is not None:
            idx = np.abs(self.t_grid[None, :] - t[:, None]).argmin(axis=1)  # the nearest epoch
            if not np.allclose(self.t_grid[idx], t, atol=1e-6):
                raise ValueError(f"blockage was sampled on the realization's epochs ({self.t_grid[0]:.3f}.."
                                 f"{self.t_grid[-1]:.3f} s): evaluate it there, got t={t}")
            blocked = self.blocked[:, idx]
        obstructed = None
        if loss_db is not None:
            loss_db = np.asarray(loss_db, float).reshape(len(t), len(p_bs_W))
            obstructed = loss_db.T > 0  # (K, N)
            if obstructed.any() and self.obstructed is None:
                raise ValueError("obstructed links need a realization drawn with nlos=True")
        sets = links if obstructed is None or not obstructed.any() else links + self.obstructed
        n_paths = 1 + max(len(link.groups) for link in sets)
        delays = np.zeros((len(p_bs_W), len(t), n_paths))
        gains = np.zeros((len(p_bs_W), len(t), n_paths), dtype=complex)
        for b, link in enumerate(links):
            los_amp = np.full(len(t), link.los_amp)
            if blocked is not None:
                los_amp[blocked[b]] *= 10.0 ** (-m.blockage.attenuation_db / 20.0)
            if obstructed is None or not obstructed[b].any():
                self._paths(link, p_bs_W[b], p_rx_W, los_amp, delays[b], gains[b])
                continue
            hit = obstructed[b]
            amp = self.obstructed[b].los_amp * 10.0 ** (-loss_db[hit, b] / 20.0)  # inf dB → 0: no direct path
            for which, source, a in ((~hit, link, los_amp[~hit]), (hit, self.obstructed[b], amp)):
                if which.any():  # boolean indexing copies: fill the copies, then write them back
                    d, g = delays[b, which], gains[b, which]
                    self._paths(source, p_bs_W[b], p_rx_W[which], a, d, g)
                    delays[b, which], gains[b, which] = d, g
        return MultipathChannels(t, p_bs_W.copy(), p_rx_W.copy(), delays, gains, float(m.carrier_hz),
                                 f"generated/{m.params.name}")

    def _paths(self, link: _Link, p_bs: np.ndarray, p_rx_W: np.ndarray, los_amp: np.ndarray, delays: np.ndarray,
               gains: np.ndarray) -> None:
        """Fill delays/gains (N, P) of one link at the receiver positions (N, 3) (unused paths stay at g = 0)."""
        m = self.model
        k = 2j * np.pi * m.carrier_hz / SPEED_OF_LIGHT
        d_los = np.linalg.norm(p_rx_W - p_bs, axis=1)  # (N,)
        ray_len = (np.linalg.norm(link.scatterers - p_bs, axis=1)[None, :]
                   + np.linalg.norm(p_rx_W[:, None, :] - link.scatterers[None, :, :], axis=2))  # (N, R)
        ray_g = link.ray_amp[None, :] * np.exp(-k * ray_len)
        loss = 10.0 ** (-(m.params.pathloss_db(d_los, m.carrier_hz) - link.sf_db) / 20.0)  # (N,)
        delays[:, :] = (d_los / SPEED_OF_LIGHT)[:, None]
        gains[:, 0] = loss * los_amp * np.exp(-k * d_los)
        for p, members in enumerate(link.groups, start=1):
            w = np.abs(link.ray_amp[members]) ** 2
            delays[:, p] = (ray_len[:, members] @ (w / w.sum())) / SPEED_OF_LIGHT
            gains[:, p] = loss * ray_g[:, members].sum(axis=1)


@dataclass(frozen=True)
class _Link:
    scatterers: np.ndarray  # (R, 3) one per ray
    ray_amp: np.ndarray  # (R,) complex amplitude with the random initial phase
    groups: list[np.ndarray]  # ray indices summed into each NLOS path
    los_amp: float
    sf_db: float


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _rms_delay_spread(tau: np.ndarray, power: np.ndarray) -> float:
    w = power / power.sum()
    mean = w @ tau
    return float(np.sqrt(max(w @ tau ** 2 - mean ** 2, 1e-30)))
