"""Radio: base-station layouts, 5G numerology, range models and the range message.

Imports only numpy and scipy.
"""

from ._errors import UnknownNameError, unknown_name
from ._layout import PAPER_BS_POSITIONS, BsLayout
from ._measurement import RangeMeasurement
from ._range_model import RANGE_MODELS, RangeModel, epoch_times, simulate_ranges
from ._scenario import SCENARIOS, SPEED_OF_LIGHT, Scenario, get_scenario

__all__ = [
    "PAPER_BS_POSITIONS",
    "RANGE_MODELS",
    "SCENARIOS",
    "SPEED_OF_LIGHT",
    "BsLayout",
    "RangeMeasurement",
    "RangeModel",
    "Scenario",
    "UnknownNameError",
    "epoch_times",
    "get_scenario",
    "simulate_ranges",
    "unknown_name",
]
