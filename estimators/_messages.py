"""Messages that flow into estimators and the state they report."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from toa5g.radio import RangeMeasurement


@dataclass(frozen=True, slots=True)
class ImuSample:
    """One IMU reading.

    Args:
        t: sample time [s].
        w_WB_B: (3,) gyro, angular velocity of B in W expressed in B [rad/s].
        aproper_WB_B: (3,) accelerometer, specific force of B expressed in B [m/s²].
    """

    t: float
    w_WB_B: np.ndarray
    aproper_WB_B: np.ndarray


@dataclass(frozen=True, slots=True)
class GroundTruth:
    """The true state, for baselines and metrics only (real estimators ignore it).

    Args:
        t: time [s].
        p_WB: (3,) position [m]. q_WB: (4,) orientation, wxyz. v_WB: (3,) velocity in W [m/s].
        b_g, b_a: (3,) the IMU's true gyro [rad/s] and accelerometer [m/s²] biases where the source knows them
            (a simulated IMU), else None.
    """

    t: float
    p_WB: np.ndarray
    q_WB: np.ndarray
    v_WB: np.ndarray
    b_g: np.ndarray | None = None
    b_a: np.ndarray | None = None


@dataclass(frozen=True, kw_only=True)
class InitialState:
    """The prior a run's estimator is built from.

    Args:
        t: time of the prior [s].
        p_WB: (3,) position [m]. q_WB: (4,) orientation, wxyz. v_WB: (3,) velocity [m/s].
        b_g: (3,) gyro bias [rad/s]. b_a: (3,) accelerometer bias [m/s²].
    """

    t: float
    p_WB: np.ndarray
    q_WB: np.ndarray
    v_WB: np.ndarray = field(default_factory=lambda: np.zeros(3))
    b_g: np.ndarray = field(default_factory=lambda: np.zeros(3))
    b_a: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        for name, dim in (("p_WB", 3), ("q_WB", 4), ("v_WB", 3), ("b_g", 3), ("b_a", 3)):
            value = np.array(getattr(self, name), dtype=float)
            if value.shape != (dim,) or not np.all(np.isfinite(value)):
                raise ValueError(f"InitialState.{name} must be {dim} finite numbers, got {value!r}")
            object.__setattr__(self, name, value)
        norm = np.linalg.norm(self.q_WB)
        if abs(norm - 1.0) > 1e-3:
            raise ValueError(f"InitialState.q_WB must be a unit quaternion (wxyz), got norm {norm:.6f}")
        object.__setattr__(self, "q_WB", self.q_WB / norm)


@dataclass(frozen=True, slots=True)
class StateEstimate:
    """An estimator's current state.

    Args:
        t: time of the estimate [s]. p_WB [m], q_WB (wxyz), v_WB [m/s], b_g [rad/s], b_a [m/s²].
        cov: (15, 15) error covariance in the order [δθ, δb_g, δv, δb_a, δp] (δθ local, in B),
            or None when the estimator has none.
    """

    t: float
    p_WB: np.ndarray
    q_WB: np.ndarray
    v_WB: np.ndarray
    b_g: np.ndarray
    b_a: np.ndarray
    cov: np.ndarray | None = None


Message = ImuSample | RangeMeasurement | GroundTruth
