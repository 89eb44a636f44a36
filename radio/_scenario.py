"""The paper's three 5G NR scenarios and their OFDM numerology (TS 38.211 §4.2, 4096-point FFT)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ._errors import unknown_name
from ._numerology import Numerology

SPEED_OF_LIGHT = 299_792_458.0
"""Speed of light in vacuum [m/s]."""

FFT_SIZE = 4096
SUBCARRIERS_PER_RB = 12


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """One radio scenario: carrier, numerology and the channel model it stands for.

    Args:
        name: short name used on the command line.
        channel_model: the channel model's published name.
        carrier_hz: carrier frequency [Hz].
        scs_hz: subcarrier spacing [Hz] (15, 30, 60 or 120 kHz).
        n_rb: number of resource blocks the PRS occupies.
        nominal_bandwidth_hz: the channel bandwidth the scenario is quoted with [Hz].
    """

    name: str
    channel_model: str
    carrier_hz: float
    scs_hz: float
    n_rb: int
    nominal_bandwidth_hz: float

    def __post_init__(self) -> None:
        if self.scs_hz not in (15e3, 30e3, 60e3, 120e3):
            raise ValueError(f"scs_hz must be 15e3, 30e3, 60e3 or 120e3 Hz, got {self.scs_hz!r}")
        if not 1 <= self.n_rb <= 275:
            raise ValueError(f"n_rb must be in 1..275, got {self.n_rb!r}")
        if self.carrier_hz <= 0:
            raise ValueError(f"carrier_hz must be > 0 Hz, got {self.carrier_hz!r}")

    @property
    def numerology(self) -> Numerology:
        """The OFDM numerology of this scenario (4096-point FFT)."""
        return Numerology(self.scs_hz, FFT_SIZE)

    @property
    def sample_rate_hz(self) -> float:
        """OFDM sample rate fs = 4096 · SCS [Hz]."""
        return FFT_SIZE * self.scs_hz

    @property
    def sample_spacing_m(self) -> float:
        """Range spanned by one sample, c / fs [m]."""
        return SPEED_OF_LIGHT / self.sample_rate_hz

    @property
    def quantization_sigma_m(self) -> float:
        """Std of a uniform one-sample quantization error, c / (fs·√12) [m]."""
        return self.sample_spacing_m / math.sqrt(12.0)

    @property
    def occupied_bandwidth_hz(self) -> float:
        """Bandwidth of the occupied subcarriers, 12 · n_rb · SCS [Hz]."""
        return SUBCARRIERS_PER_RB * self.n_rb * self.scs_hz


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario(name="industrial", channel_model="QuaDRiGa_Industrial_LOS", carrier_hz=5e9,
                 scs_hz=30e3, n_rb=275, nominal_bandwidth_hz=100e6),
        Scenario(name="3gpp", channel_model="3GPP_38.901_Indoor_LOS", carrier_hz=28e9,
                 scs_hz=60e3, n_rb=275, nominal_bandwidth_hz=200e6),
        Scenario(name="mmmagic", channel_model="mmMAGIC_Indoor_LOS", carrier_hz=78e9,
                 scs_hz=120e3, n_rb=275, nominal_bandwidth_hz=400e6),
    )
}
"""The paper's scenarios (its Table "5G system configurations"), by short name."""


def get_scenario(name: str | Scenario) -> Scenario:
    """Return the scenario called ``name`` (or ``name`` itself if it already is one)."""
    if isinstance(name, Scenario):
        return name
    try:
        return SCENARIOS[name]
    except KeyError:
        raise unknown_name("scenario", name, SCENARIOS) from None
