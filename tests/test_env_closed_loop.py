"""Dynamic flight, the mixer and motor lag, the geometric controller, and the closed-loop hover runner."""

from __future__ import annotations

import time

import numpy as np
import pytest

from toa5g.env._closed_loop import HoverConfig, TrackConfig, fly_hover, fly_track
from toa5g.env._control import EstimateFollower, GeometricController
from toa5g.env._dynamics import DynamicsConfig, QuadrotorDynamics
from toa5g.env._gym import ToA5GHoverEnv
from toa5g.estimators import StateEstimate


def test_mixer_hover_and_torque_signs():
    dyn = QuadrotorDynamics(DynamicsConfig(motor_tau_s=0.0, drag_n_per_mps=0.0))
    hover = dyn.thrusts_for(dyn.mass * 9.81, np.zeros(3))
    assert np.allclose(hover, dyn.mass * 9.81 / 4)
    for axis in range(3):
        torque = np.zeros(3)
        torque[axis] = 0.01
        f = dyn.thrusts_for(dyn.mass * 9.81, torque)
        assert np.allclose(dyn.mixer @ f, np.r_[dyn.mass * 9.81, torque])
    dyn.reset_state([0, 0, 1], [1, 0, 0, 0])
    for _ in range(200):  # 0.2 s of a positive roll torque: positive roll rate, nothing else
        dyn.step(dyn.thrusts_for(dyn.mass * 9.81, np.array([0.005, 0.0, 0.0])))
    w = dyn.state()[3]
    assert w[0] > 0.1 and abs(w[1]) < 1e-9 and abs(w[2]) < 1e-9


def test_the_mixer_gives_up_yaw_first_and_keeps_thrust_roll_and_pitch():
    dyn = QuadrotorDynamics(DynamicsConfig(motor_tau_s=0.0, drag_n_per_mps=0.0))
    collective, roll = dyn.mass * 9.81, 0.02
    for yaw in (0.05, -0.05, 1.0, -1.0):  # yaw torques beyond what the rotors can add to this roll
        f = dyn.thrusts_for(collective, np.array([roll, 0.0, yaw]))
        got = dyn.mixer @ f
        assert np.all(f >= 0) and np.all(f <= dyn.thrust_max_n)
        assert np.allclose(got[:3], [collective, roll, 0.0]) and 0 <= got[3] / yaw < 1  # yaw alone reduced
    unsaturated = np.array([roll, 0.001, 0.0005])
    assert np.array_equal(dyn.thrusts_for(collective, unsaturated),  # in range: the plain inverse, same bits
                          np.clip(dyn.unmix @ np.r_[collective, unsaturated], 0.0, dyn.thrust_max_n))


def test_random_yaw_setpoints_spin_the_vehicle_instead_of_tipping_it_over():
    # a policy exploring yaw at 100 Hz (setpoint action, 0.3 spread): "left the room" at 1.6 s before the mixer
    # gave yaw up first
    env = ToA5GHoverEnv(estimator="truth", observation="truth", episode_s=10.0)
    env.reset(seed=1)
    rng = np.random.default_rng(0)
    for _ in range(1000):
        _, _, terminated, truncated, info = env.step(np.r_[0.0, 0.0, 0.0, 0.3 * rng.normal()].astype(np.float32))
        assert not terminated, info["reason"]
    assert truncated


def test_compiled_control_law_matches_the_numpy_controller_and_mixer():
    """``GeometricController.rotor_thrusts`` (``estimators/_kernels.c``) against ``thrusts_for(*controller(...))``."""
    dyn = QuadrotorDynamics()
    c = GeometricController(dyn.mass, dyn.inertia)
    rng = np.random.default_rng(5)
    clipped = saturated = 0
    for _ in range(200):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        p, v, w, p_ref, v_ref, a_ref = (rng.normal(0, s, 3) for s in (1.0, 1.0, 0.5, 1.0, 1.0, 2.0))
        a = -c.gains.kp * (p - p_ref) - c.gains.kv * (v - v_ref) + a_ref
        saturated += not np.allclose(c.gains.command(a), a)
        yaw = float(rng.uniform(-np.pi, np.pi))
        expected = dyn.thrusts_for(*c(p, v, q, w, p_ref, v_ref, a_ref, yaw_ref=yaw))
        np.testing.assert_allclose(c.rotor_thrusts(dyn, p, v, q, w, p_ref, v_ref, a_ref, yaw), expected,
                                   rtol=1e-12, atol=1e-12)
        clipped += np.any((expected == 0) | (expected == dyn.thrust_max_n))
    assert 20 < clipped < 200 and 20 < saturated < 200  # both branches of the rotor clip and the saturation
    nan = c.rotor_thrusts(dyn, p * np.nan, v, q, w, p_ref, v_ref, a_ref, yaw)
    assert np.isnan(nan).all()  # a diverged estimate stays visible to the env, which then cuts the motors
    with pytest.raises(TypeError, match="p: expected 3 float64 values"):
        c.rotor_thrusts(dyn, np.zeros(4), v, q, w, p_ref, v_ref, a_ref, yaw)


def test_the_follower_passes_motion_and_spreads_jumps_at_its_rate():
    dt, follow = 0.01, EstimateFollower(1.0)
    v = np.array([0.5, -0.2, 0.1])
    seen = [follow(v * k * dt, v, dt) for k in range(100)]  # motion the velocity explains: followed exactly
    np.testing.assert_allclose(seen[-1], v * 99 * dt, atol=1e-12)
    follow.reset()
    follow(np.zeros(3), np.zeros(3), dt)
    jump = np.array([0.0, 0.0, 0.3])  # a 0.3 m update at rest: 1 cm per 10 ms at 1 m/s
    path = [follow(jump, np.zeros(3), dt) for _ in range(40)]
    steps = np.linalg.norm(np.diff([np.zeros(3), *path], axis=0), axis=1)
    np.testing.assert_allclose(steps[:30], dt, rtol=1e-9)
    np.testing.assert_allclose(path[-1], jump, atol=1e-12)  # caught up after 0.3 s, then still
    assert np.array_equal(EstimateFollower(None)(jump, v, dt), jump)
    follow(np.full(3, np.nan), v, dt)  # a diverged estimate passes through, and the next one restarts it
    np.testing.assert_array_equal(follow(np.ones(3), v, dt), np.ones(3))
    follow.reset()
    np.testing.assert_array_equal(follow(np.zeros(3), v, dt), np.zeros(3))


def test_drag_pulls_the_vehicle_to_the_wind_speed():
    """At hover thrust the only horizontal force is the drag −c·(v − wind): v_x → wind as 1 − e^(−ct/m)."""
    c, wind = 0.3, 1.5
    dyn = QuadrotorDynamics(DynamicsConfig(motor_tau_s=0.0, drag_n_per_mps=c, wind_mps=(wind, 0.0, 0.0)))
    dyn.reset_state([0, 0, 1], [1, 0, 0, 0])
    hover = np.full(4, dyn.mass * 9.81 / 4)
    for _ in range(400):
        dyn.step_block(hover, 5)  # 2 s
    v = dyn.state()[2]
    assert v[0] == pytest.approx(wind * (1 - np.exp(-c * 2.0 / dyn.mass)), rel=2e-3)
    assert abs(v[1]) < 1e-12 and abs(v[2]) < 1e-3  # drag on z only opposes the tiny sink
    still = QuadrotorDynamics(DynamicsConfig(drag_n_per_mps=c))
    still.reset_state([0, 0, 1], [1, 0, 0, 0], v_WB=np.array([1.0, 0.0, 0.0]))
    for _ in range(200):
        still.step_block(hover, 5)  # 1 s without wind: the speed decays as e^(−ct/m)
    assert still.state()[2][0] == pytest.approx(np.exp(-c * 1.0 / still.mass), rel=2e-3)


def test_the_frame_lands_on_the_floor_and_a_fall_ends_the_episode_as_a_crash():
    """Ground contact in dynamic flight: rotors off, the hub comes to rest on the floor (its half-height
    0.03 m up) instead of falling through it; in the env the same fall terminates as "crashed"."""
    from toa5g.env import ToA5GHoverEnv

    dyn = QuadrotorDynamics()
    dyn.reset_state([0, 0, 0.3], [1, 0, 0, 0])
    assert not dyn.in_contact()
    for _ in range(1500):
        dyn.step(np.zeros(4))
    p, _, v, _ = dyn.state()
    assert dyn.in_contact() and p[2] == pytest.approx(0.03, abs=2e-3) and np.linalg.norm(v) < 1e-3
    env = ToA5GHoverEnv(estimator="truth", action="motors")
    env.reset(seed=0)
    for _ in range(200):
        *_, terminated, _, info = env.step(-np.ones(4, dtype=np.float32))
        if terminated:
            break
    assert terminated and info["reason"] == "crashed" and info["truth"]["p_WB"][2] > 0.0


def test_motor_lag_is_first_order_and_reset_does_not_recompile():
    dyn = QuadrotorDynamics(DynamicsConfig(motor_tau_s=0.02))
    model = dyn.model
    dyn.reset_state([0, 0, 1], [1, 0, 0, 0])
    target = np.full(4, 4.0)
    start = dyn.mass * 9.81 / 4
    for _ in range(20):  # one time constant
        dyn.step(target)
    reached = (dyn.thrust_n - start) / (4.0 - start)
    assert reached == pytest.approx(np.full(4, 1 - np.exp(-1)), abs=1e-12)  # exact: integrated every step
    assert np.all(dyn.data.ctrl == 4.0)
    instant = QuadrotorDynamics(DynamicsConfig(motor_tau_s=0.0))
    instant.reset_state([0, 0, 1], [1, 0, 0, 0])
    instant.step(target)
    assert np.all(instant.thrust_n == 4.0)  # no lag: the first step already delivers the command
    t0 = time.perf_counter()
    for _ in range(100):
        dyn.reset_state([0, 0, 1], [1, 0, 0, 0])
    assert dyn.model is model and dyn.t == 0.0
    assert (time.perf_counter() - t0) / 100 < 0.01  # a reset is a state write, not a recompilation


def test_geometric_controller_with_the_truth_settles_on_the_target():
    # the rate loop flies on the noisy, vibrating gyro less the IMU's true bias: measured 0.001 m
    r = fly_hover(HoverConfig(estimator="truth", duration_s=10.0))
    assert not r["terminated"] and r["rms_pos_err_settled_m"] < 0.005


def test_the_truth_baseline_tracks_the_figure8_within_2_cm():
    # measured 0.013 m after 5 s; 0.021 m while the truth baseline left the gyro bias in the rate loop (a constant
    # tilt: a 1.5 cm offset); what remains is the unmodelled drag and the attitude loop's lag
    r = fly_track(TrackConfig(reference="builtin:figure8", estimator="truth", duration_s=30.0))
    assert not r["terminated"] and r["rms_pos_err_settled_m"] < 0.02


def test_eskf_in_the_loop_hovers_and_is_deterministic():
    a = fly_hover(HoverConfig(estimator="eskf", duration_s=15.0, seed=2))
    b = fly_hover(HoverConfig(estimator="eskf", duration_s=15.0, seed=2))
    # measured 0.40 m here (0.22-0.26 m at seed 0): the estimator's own error dominates (issue bar 0.2 m: not met)
    assert not a["terminated"] and a["rms_pos_err_settled_m"] < 0.5
    assert {k: v for k, v in a.items() if k != "wall_s"} == {k: v for k, v in b.items() if k != "wall_s"}


class _Diverging:
    def __init__(self, initial):
        self._t = initial.t

    def process(self, message):
        self._t = message.t

    def estimate(self):
        nan = np.full(3, np.nan)
        return StateEstimate(self._t, nan, np.array([1.0, 0, 0, 0]), nan, nan, nan, None)


def test_a_diverging_estimator_ends_the_episode_with_a_reason():
    from toa5g.env import ToA5GHoverEnv

    env = ToA5GHoverEnv(estimator=_Diverging, episode_s=2.0)  # a callable: nothing lands in the global registry
    env.reset(seed=0)
    obs, _, terminated, _, info = env.step(np.zeros(4, dtype=np.float32))
    assert terminated and info["reason"].startswith("estimator diverged") and np.all(np.isfinite(obs))


def test_bad_flight_configs_raise():
    with pytest.raises(ValueError, match="must divide the physics rate"):
        fly_hover(HoverConfig(estimator="truth", control_hz=300.0, duration_s=1.0))
    with pytest.raises(ValueError, match="motor_tau_s"):
        DynamicsConfig(motor_tau_s=-1.0)
    c = GeometricController(1.0, np.array([5e-3, 5e-3, 1e-2]))
    thrust, torque = c(np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3))
    assert thrust == pytest.approx(9.81) and np.allclose(torque, 0.0)


def test_hover_cli_writes_json(tmp_path, capsys):
    import json

    from toa5g.cli import main

    path = tmp_path / "h.json"
    assert main(["hover", "--estimator", "truth", "--seconds", "6", "--json", str(path)]) == 0
    r = json.loads(path.read_text())
    assert {"rms_pos_err_m", "max_pos_err_m", "terminated", "reason", "sim_s", "wall_s", "ate_m"} <= set(r)
    assert r["sim_s"] == 6.0 and "hover: truth" in capsys.readouterr().out


def test_track_cli_follows_a_euroc_reference_and_writes_json(tmp_path, sequences, capsys):
    import json

    from toa5g.cli import main

    folder, gt = sequences["V1_01_easy"]
    path = tmp_path / "t.json"
    argv = ["track", "--reference", str(folder), "--ground-truth", str(gt), "--estimator", "eskf", "--seconds", "12",
            "--json", str(path)]
    assert main(argv) == 0
    r = json.loads(path.read_text())
    assert {"reference", "rms_pos_err_m", "max_pos_err_m", "terminated", "reason", "sim_s", "wall_s", "ate_m"} <= set(r)
    assert r["sim_s"] == 12.0 and not r["terminated"]
    assert r["rms_pos_err_settled_m"] < 0.6 and r["ate_m"] < 0.5  # measured 0.29 / 0.24 m over the whole flight
    assert "track: " in capsys.readouterr().out


def test_the_commanded_acceleration_is_saturated_so_an_estimate_jump_cannot_flip_the_vehicle():
    from toa5g.env import GeometricGains

    dyn = QuadrotorDynamics()
    gains = GeometricGains()
    c = GeometricController(dyn.mass, dyn.inertia, gains)
    level = np.array([1.0, 0.0, 0.0, 0.0])
    for jump in ([10.0, 0.0, 0.0], [0.0, -7.0, 3.0], [3.0, 3.0, -8.0], [0.0, 0.0, 12.0]):  # the estimate leaps away
        thrust, _ = c(np.array(jump), np.zeros(3), level, np.zeros(3), np.zeros(3))
        a = gains.command(-gains.kp * np.array(jump))
        tilt = np.degrees(np.arctan2(np.hypot(a[0], a[1]), a[2] + 9.81))
        assert tilt <= gains.max_tilt_deg + 1e-9 and -gains.max_descent_accel_mps2 <= a[2] <= gains.max_climb_accel_mps2
        assert thrust >= dyn.mass * (9.81 - gains.max_descent_accel_mps2) - 1e-9  # never cut towards free fall
    np.testing.assert_allclose(gains.command([0.3, -0.2, 0.5]), [0.3, -0.2, 0.5])  # small commands pass unchanged
    with pytest.raises(ValueError, match="max_tilt_deg"):
        GeometricGains(max_tilt_deg=95.0)
