"""Closed-loop flight: MuJoCo dynamics, IMU + ToA, an estimator, and a controller that sees only the estimate.

``fly_hover(...)`` is the experiment behind the hover benchmarks: the quadrotor starts at a seeded random
offset from the target and the geometric controller holds the target from the estimated state.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from toa5g.estimators import GroundTruth, ImuSample, InitialState, make_estimator, quat_to_rot
from toa5g.radio import BsLayout, RangeModel, RangeSampler

from ._control import GeometricController, GeometricGains
from ._dynamics import DynamicsConfig, QuadrotorDynamics
from ._imu import ImuData, ImuNoiseModel, VibrationModel

IMU_RATE_HZ = 200.0
MAX_TILT_DEG = 60.0


@dataclass(frozen=True, kw_only=True)
class HoverConfig:
    """One closed-loop hover flight.

    Args:
        estimator: registered estimator name (``truth`` flies on the true state).
        scenario, bs, radio: the ToA setting (as in the replay); range_rate_hz: ToA epochs per second.
        duration_s: flight time [s]; control_hz: controller rate (divides the 1 kHz physics rate).
        target: (3,) hover point in W [m]; start_offset_m: half-width of the uniform start offset [m].
        settle_s: the first seconds are left out of ``rms_pos_err_settled_m`` (the start transient).
        vibration: rotor vibration in the IMU model. seed: one Generator for every draw.
    """

    estimator: str = "eskf"
    scenario: str = "mmmagic"
    bs: int = 5
    radio: str = "quantized"
    range_rate_hz: float = 5.0
    duration_s: float = 30.0
    control_hz: float = 100.0
    target: tuple[float, float, float] = (0.0, 0.0, 1.0)
    start_offset_m: float = 0.3
    settle_s: float = 5.0
    vibration: bool = True
    seed: int = 0


def fly_hover(config: HoverConfig = HoverConfig(), dynamics: DynamicsConfig | None = None,
              gains: GeometricGains | None = None, estimator_options: dict[str, Any] | None = None) -> dict[str, Any]:
    """Fly one hover episode and score it: RMS/max distance to the target and the estimator's ATE [m]."""
    wall0 = time.perf_counter()
    dyn = QuadrotorDynamics(dynamics)
    steps_per_control = round(1.0 / (config.control_hz * dyn.dt))
    steps_per_imu = round(1.0 / (IMU_RATE_HZ * dyn.dt))
    if abs(steps_per_control * config.control_hz * dyn.dt - 1.0) > 1e-9 or steps_per_control < 1:
        raise ValueError(f"control_hz={config.control_hz} must divide the physics rate {1 / dyn.dt:g} Hz")
    rng = np.random.default_rng(config.seed)
    start_rng, imu_rng, radio_rng, dyn_rng = rng.spawn(4)
    target = np.asarray(config.target, float)
    p0 = target + start_rng.uniform(-config.start_offset_m, config.start_offset_m, 3)
    q0 = np.array([1.0, 0.0, 0.0, 0.0])
    dyn.reset_state(p0, q0)
    n_imu = int(config.duration_s * IMU_RATE_HZ) + 2
    zeros = np.zeros((n_imu, 3))
    noise, _ = ImuNoiseModel(vibration=VibrationModel() if config.vibration else None).apply(
        ImuData(np.arange(n_imu) / IMU_RATE_HZ, zeros, zeros), imu_rng)
    layout = BsLayout.paper(config.bs)
    ranges = RangeSampler(layout, config.scenario, RangeModel(kind=config.radio, rate_hz=config.range_rate_hz),
                          radio_rng)
    estimator = make_estimator(config.estimator, InitialState(t=0.0, p_WB=p0, q_WB=q0), **(estimator_options or {}))
    controller = GeometricController(dyn.mass, dyn.inertia, gains)
    steps_per_range = round(1.0 / (config.range_rate_hz * dyn.dt))

    n_control = round(config.duration_s * config.control_hz)
    true_p, est_p = np.empty((n_control, 3)), np.empty((n_control, 3))
    gyro = np.zeros(3)
    thrusts = dyn.thrusts_for(dyn.mass * 9.81, np.zeros(3))
    reason, k_imu, step = "", 0, 0
    for c in range(n_control):
        s = estimator.estimate()
        p_t, q_t, v_t, w_t = dyn.state()
        true_p[c], est_p[c] = p_t, s.p_WB
        if not (np.all(np.isfinite(s.p_WB)) and np.all(np.isfinite(s.q_WB))):
            reason = "estimator diverged"
            break
        w_ctrl = w_t if config.estimator == "truth" else gyro - s.b_g
        thrust, torque = controller(s.p_WB, s.v_WB, s.q_WB, w_ctrl, target)
        thrusts = dyn.thrusts_for(thrust, torque)
        for _ in range(steps_per_control):
            t_now = dyn.t
            w_m, a_m = dyn.step(thrusts, dyn_rng)
            if step % steps_per_imu == 0:
                gyro = w_m + noise.w_WB_B[k_imu]
                estimator.process(ImuSample(t_now, gyro, a_m + noise.aproper_WB_B[k_imu]))
                estimator.process(GroundTruth(t_now, p_t, q_t, v_t))
                k_imu += 1
            if step % steps_per_range == 0:
                for z in ranges.measure(t_now, p_t):
                    estimator.process(z)
            p_t, q_t, v_t, w_t = dyn.state()
            step += 1
        tilt = np.degrees(np.arccos(np.clip(quat_to_rot(q_t)[2, 2], -1.0, 1.0)))
        if p_t[2] < 0.05 or dyn.in_contact():
            reason = "crashed"
        elif tilt > MAX_TILT_DEG:
            reason = f"tilt {tilt:.0f} deg > {MAX_TILT_DEG:.0f}"
        if reason:
            break
    n = c + 1 if reason else n_control
    err = np.linalg.norm(true_p[:n] - target, axis=1)
    settled = err[round(config.settle_s * config.control_hz):]
    return {
        "estimator": config.estimator, "scenario": config.scenario, "bs": config.bs, "radio": config.radio,
        "seed": config.seed, "rms_pos_err_m": float(np.sqrt(np.mean(err ** 2))), "max_pos_err_m": float(err.max()),
        "rms_pos_err_settled_m": float(np.sqrt(np.mean(settled ** 2))) if settled.size else None,
        "ate_m": float(np.sqrt(np.mean(np.sum((est_p[:n] - true_p[:n]) ** 2, axis=1)))),
        "terminated": bool(reason), "reason": reason, "sim_s": n / config.control_hz,
        "wall_s": time.perf_counter() - wall0,
    }
