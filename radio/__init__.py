"""Radio: base-station layouts, 5G NR numerology and DL-PRS, multipath channels, ToA receivers, range models.

Two ways to get ranges: the fast statistical models (``simulate_ranges``) and the signal-level chain
(``SignalRadio`` on ``MultipathChannels`` from ``ChannelModel`` or ``load_quadriga``).
Imports only numpy and scipy.
"""

from ._channel import (
    CHANNEL_PARAMETERS,
    Blockage,
    ChannelFileError,
    ChannelModel,
    ChannelParameters,
    MultipathChannels,
    load_quadriga,
)
from ._clock import OSCILLATORS, ClockModel, ClockTruth, MeasurementMaker, check_measurement
from ._deployment import (
    BUILTIN_DEPLOYMENTS,
    DEPLOYMENT_SUFFIXES,
    MATERIALS,
    MAX_BS,
    BaseStation,
    Deployment,
    DeploymentError,
    NlosModel,
    Obstacle,
    RadioSetup,
    Room,
    get_deployment,
)
from ._errors import UnknownNameError, unknown_name
from ._files import OutputPathError, atomic_output, check_output_path, write_text_atomic
from ._layout import PAPER_BS_POSITIONS, BsLayout
from ._measurement import MEASUREMENT_KINDS, RangeMeasurement, ToaDiagnostics, flag_los
from ._numerology import Numerology
from ._prs import PrsConfig, gold_sequence, legal_periodicities_slots, prs_c_init, prs_occasions, qpsk
from ._range_model import RANGE_MODELS, RangeModel, RangeSampler, epoch_times, simulate_ranges
from ._receiver import (
    DETECTORS,
    Detection,
    Detector,
    SidelobeWarning,
    crlb_range_m,
    detect,
    get_detector,
    time_domain_cir,
)
from ._scenario import SCENARIOS, SPEED_OF_LIGHT, Scenario, get_scenario
from ._schema import OptionError, Spec, check_option, check_options
from ._signal import (
    GroupedSignalSampler,
    SignalRadio,
    SignalSampler,
    Snr,
    ToaResult,
    merge_links,
    scenario_groups,
    simulate_toa,
)

__all__ = [
    "BUILTIN_DEPLOYMENTS",
    "CHANNEL_PARAMETERS",
    "DEPLOYMENT_SUFFIXES",
    "DETECTORS",
    "MATERIALS",
    "MAX_BS",
    "MEASUREMENT_KINDS",
    "OSCILLATORS",
    "PAPER_BS_POSITIONS",
    "RANGE_MODELS",
    "SCENARIOS",
    "SPEED_OF_LIGHT",
    "BaseStation",
    "Blockage",
    "BsLayout",
    "ChannelFileError",
    "ChannelModel",
    "ChannelParameters",
    "ClockModel",
    "ClockTruth",
    "Deployment",
    "DeploymentError",
    "Detection",
    "Detector",
    "GroupedSignalSampler",
    "MeasurementMaker",
    "MultipathChannels",
    "NlosModel",
    "Numerology",
    "Obstacle",
    "OptionError",
    "OutputPathError",
    "PrsConfig",
    "RadioSetup",
    "RangeMeasurement",
    "RangeModel",
    "RangeSampler",
    "Room",
    "Scenario",
    "SidelobeWarning",
    "SignalRadio",
    "SignalSampler",
    "Snr",
    "Spec",
    "ToaDiagnostics",
    "ToaResult",
    "UnknownNameError",
    "atomic_output",
    "check_measurement",
    "check_option",
    "check_options",
    "check_output_path",
    "crlb_range_m",
    "detect",
    "epoch_times",
    "flag_los",
    "get_deployment",
    "get_detector",
    "get_scenario",
    "gold_sequence",
    "legal_periodicities_slots",
    "load_quadriga",
    "merge_links",
    "prs_c_init",
    "prs_occasions",
    "qpsk",
    "scenario_groups",
    "simulate_ranges",
    "simulate_toa",
    "time_domain_cir",
    "unknown_name",
    "write_text_atomic",
]
