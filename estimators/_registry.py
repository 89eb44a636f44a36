"""The estimator protocol and the registry that resolves estimators by name."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import Any, Protocol, runtime_checkable

import numpy as np

from toa5g.radio import RangeMeasurement, Spec, check_options, unknown_name

from ._kernels import all_finite
from ._messages import ImuSample, InitialState, Message, StateEstimate


@runtime_checkable
class Estimator(Protocol):
    """What every estimator implements (see DESIGN.md, "The estimator contract").

    ``process`` takes time-ordered messages and ignores the types it does not use; data older
    than the estimator's current time raises ``ValueError``. ``estimate`` is cheap and has no
    side effects.
    """

    def process(self, message: Message) -> None: ...

    def estimate(self) -> StateEstimate: ...


EstimatorFactory = Callable[..., Estimator]
_REGISTRY: dict[str, EstimatorFactory] = {}
_OPTIONS: dict[str, Mapping[str, Spec] | None] = {}


def register_estimator(name: str, factory: EstimatorFactory, *, overwrite: bool = False,
                       options: Mapping[str, Spec] | None = None) -> None:
    """Make ``factory(initial: InitialState, **options)`` available as ``name``.

    ``options`` (name → :class:`toa5g.radio.Spec`) declares the keyword options the factory takes: ``make_estimator``
    then checks every option's type and range and refuses unknown names with the valid ones listed (an empty
    mapping: the estimator takes none). None leaves the checking to the factory.
    """
    if name in _REGISTRY and not overwrite:
        raise ValueError(f"an estimator named {name!r} is already registered (pass overwrite=True)")
    _REGISTRY[name] = factory
    _OPTIONS[name] = None if options is None else MappingProxyType(dict(options))


def estimator_options(name: str) -> Mapping[str, Spec] | None:
    """The option specs ``name`` was registered with (None: not declared)."""
    if name not in _REGISTRY:
        raise unknown_name("estimator", name, _REGISTRY)
    return _OPTIONS[name]


def estimator_names() -> tuple[str, ...]:
    """Names of the registered estimators."""
    return tuple(sorted(_REGISTRY))


def make_estimator(name: str, initial: InitialState, **options: Any) -> Estimator:
    """Build a fresh estimator ``name`` from the prior ``initial``."""
    try:
        factory = _REGISTRY[name]
    except KeyError:
        raise unknown_name("estimator", name, _REGISTRY) from None
    specs = _OPTIONS[name]
    if specs is not None:
        passed = {k: v for k, v in options.items() if k != "config"}  # a whole config object is checked by its type
        options = {**options, **check_options(name, passed, specs)}
    return factory(initial, **options)


def check_time(current_t: float, t: float, what: str) -> None:
    """Raise ValueError when a message at ``t`` is older than the estimator's ``current_t``."""
    if t < current_t - 1e-9:
        raise ValueError(
            f"out-of-order {what} at t={t:.6f} s: the estimator is already at t={current_t:.6f} s; "
            "feed messages sorted by time"
        )


def checked_imu(sample: ImuSample) -> tuple[np.ndarray, np.ndarray]:
    """(gyro, accelerometer) of an IMU sample as float arrays; ValueError if any value is NaN/inf."""
    w, a = np.ascontiguousarray(sample.w_WB_B, float), np.ascontiguousarray(sample.aproper_WB_B, float)
    if not all_finite(w, a):  # compiled: NumPy reductions on 3 values cost microseconds, at the IMU rate
        raise ValueError(f"IMU sample at t={sample.t:.6f} s is not finite (gyro {w}, accel {a})")
    return w, a


def usable_range(z: RangeMeasurement) -> bool:
    """A finite range with a positive sigma from a finite BS position (others are counted and skipped)."""
    if not (math.isfinite(z.range) and z.sigma > 0):
        return False
    try:
        return all_finite(z.p_WA)
    except TypeError:  # not a float64 array (a tuple, say)
        return all_finite(np.ascontiguousarray(z.p_WA, float))


class UnsupportedMeasurement(ValueError):
    """A range of a kind (``RangeMeasurement.kind``) the estimator does not model."""


def check_kind(estimator: str, z: RangeMeasurement, kinds: tuple[str, ...]) -> None:
    """Raise ``UnsupportedMeasurement`` unless ``z.kind`` is one of the ``kinds`` the estimator models: a
    pseudorange or a difference fused as a ToA range would be wrong by the clock terms, silently."""
    if z.kind not in kinds:
        raise UnsupportedMeasurement(
            f"{estimator} takes {', '.join(kinds)} measurements, got a {z.kind!r} range (t={z.t:.6f} s, BS "
            f"{z.bs_id}); use an estimator that models it (eskf, graph and multilat take toa, pseudorange, tdoa "
            "and rtt) or --measurement toa")
