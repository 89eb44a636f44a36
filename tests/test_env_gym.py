"""ToA5GHover-v0: registration, the Gymnasium checker, determinism, vector envs, bad input, rendering."""

from __future__ import annotations

import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import toa5g  # noqa: F401  (registers the environments)
from toa5g.env import ToA5GHoverEnv
from toa5g.estimators import Eskf, EskfConfig


def test_import_toa5g_registers_and_module_prefix_works():
    code = ("import toa5g, sys; assert 'gymnasium' not in sys.modules; import gymnasium as gym; "
            "gym.make('ToA5GHover-v0'); print('ok')")
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout == "ok\n"
    code = "import gymnasium as gym; gym.make('toa5g:ToA5GHover-v0'); print('ok')"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout == "ok\n"


@pytest.mark.parametrize("action", ["setpoint", "ctbr", "motors"])
def test_check_env_passes_without_warnings(action):
    env = gym.make("ToA5GHover-v0", action=action, episode_s=2.0).unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env, skip_render_check=True)


def _rollout(seed: int, steps: int = 200) -> list[np.ndarray]:
    env = gym.make("ToA5GHover-v0", episode_s=5.0)
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    out = [obs]
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample() * 0.1)
        assert reward == pytest.approx(sum(info["reward_terms"].values()), abs=0)
        out.append(obs)
        if terminated or truncated:
            break
    return out


def test_same_seed_same_bytes_other_seed_other_rollout():
    a, b, c = _rollout(3), _rollout(3), _rollout(4)
    assert len(a) == 201 and all(x.tobytes() == y.tobytes() for x, y in zip(a, b, strict=True))
    assert any(x.tobytes() != y.tobytes() for x, y in zip(a, c, strict=True))


@pytest.mark.parametrize("env_id", ["ToA5GHover-v0", "ToA5GTrack-v0"])
@pytest.mark.parametrize("mode", ["sync", "async"])
def test_vector_envs_run_through_many_autoresets(mode, env_id):
    """5,000 steps of random actions with 0.3 s episodes (30 steps: many crashes and time limits, so the sub-envs
    drift out of phase): the info stacks, with the same keys and shapes at every step."""
    n = 2
    envs = gym.make_vec(env_id, num_envs=n, vectorization_mode=mode, episode_s=0.3)
    obs, info = envs.reset(seed=0)
    envs.action_space.seed(0)
    assert obs.shape == (n, 19)
    shapes = {k: np.shape(v) for k, v in info["ranges"].items() if not k.startswith("_")}  # (not the masks)
    ends = 0
    for _ in range(5000):
        obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())
        assert obs.shape == (n, 19) and reward.shape == (n,) and np.all(np.isfinite(obs))
        assert {k: np.shape(v) for k, v in info["ranges"].items() if not k.startswith("_")} == shapes == {
            "t": (n, 1), "range_m": (n, 1, 5), "valid": (n, 1, 5), "los": (n, 1, 5)}
        assert info["t"].dtype == np.float64 and np.all(info["t"] <= 0.3)
        ends += int(np.sum(terminated | truncated))
    assert ends >= 5000 * n // 31  # every sub-env ends at least once per 30 steps (+1 for the reset step)
    envs.close()


def test_the_spec_knows_the_episode_length_and_the_clock_does_not_drift():
    env = gym.make("ToA5GHover-v0", estimator="truth", episode_s=2.0, control_hz=50.0)
    assert env.spec.max_episode_steps == 100 and env.unwrapped.max_episode_steps == 100
    env.reset(seed=0)
    for k in range(1, 101):
        _, _, terminated, truncated, info = env.step(np.zeros(4, np.float32))
        assert info["t"] == k * 20 / 1000.0  # an integer physics tick, not a sum of floats
        assert not terminated and truncated == (k == 100)
    assert info["t"] == 2.0
    assert gym.make("ToA5GTrack-v0", episode_s=1.5).spec.max_episode_steps == 150
    assert gym.make("ToA5GHover-v0", max_episode_steps=7).spec.max_episode_steps == 7  # the caller's limit


def test_check_env_with_its_render_check_passes_headless_without_mujoco_gl():
    """A fresh process with no MUJOCO_GL and no display: ``import toa5g`` picks EGL (or OSMesa) for MuJoCo."""
    import os

    code = ("import gymnasium as gym, toa5g, os; from gymnasium.utils.env_checker import check_env\n"
            "for i in ('ToA5GHover-v0', 'ToA5GTrack-v0'):\n"
            "    check_env(gym.make(i, render_mode='rgb_array', episode_s=1.0).unwrapped, skip_render_check=False)\n"
            "print(os.environ['MUJOCO_GL'])")
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY",
                                                             "PYOPENGL_PLATFORM")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() in ("egl", "osmesa")


def test_bad_actions_and_configs_raise():
    env = gym.make("ToA5GHover-v0", episode_s=1.0)
    env.reset(seed=0)
    for bad in (np.full(4, np.nan), np.zeros(3), np.array([0, 0, np.inf, 0])):
        with pytest.raises(ValueError, match="action must be"):
            env.step(bad)
    with pytest.raises(KeyError, match="Did you mean 'eskf'"):
        gym.make("ToA5GHover-v0", estimator="eskff")
    with pytest.raises(TypeError, match="unknown keyword of ToA5GHoverEnv 'speed'; valid: action, bs, "):
        gym.make("ToA5GHover-v0", speed=3)
    with pytest.raises(ValueError, match=r"2\.\.5 BS"):
        gym.make("ToA5GHover-v0", bs=0)
    with pytest.raises(ValueError, match="must divide the physics rate"):
        gym.make("ToA5GHover-v0", control_hz=300.0)
    with pytest.raises(ValueError, match="action must be one of"):
        gym.make("ToA5GHover-v0", action="torques")


def test_a_user_estimator_class_plugs_in_and_truth_is_only_in_info():
    env = gym.make("ToA5GHover-v0", estimator=lambda initial: Eskf(initial, EskfConfig()), episode_s=2.0)
    obs, info = env.reset(seed=0)
    obs, _, _, _, info = env.step(np.zeros(4, dtype=np.float32))
    est_err = obs[:3] + env.unwrapped.target - info["estimate"]["p_WB"]
    assert np.allclose(est_err, 0.0, atol=1e-5)  # the observation is the estimate
    assert "p_WB" in info["truth"] and info["position_sigma_m"] > 0 and info["ranges"]["valid"].tolist() == [[True] * 5]


def test_compiled_observation_matches_its_numpy_definition():
    """``estimators/_kernels.c: observation`` against the documented layout written in NumPy, with the box clip and
    non-finite entries zeroed (a diverged estimate); values beyond float32's range clip to the box."""
    from toa5g.estimators import quat_to_rot_single
    from toa5g.estimators._kernels import observation

    space = ToA5GHoverEnv().observation_space
    rng = np.random.default_rng(2)
    for trial in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        p, v, w, p_ref, v_ref = (rng.normal(0, 15, 3) for _ in range(5))
        if trial % 5 == 0:
            p[trial % 3] = (np.nan, np.inf, 1e300)[trial % 3]
        last = rng.uniform(-1, 1, 4).astype(np.float32)
        R = quat_to_rot_single(q)
        with np.errstate(invalid="ignore", over="ignore"):
            expected = np.concatenate([p - p_ref, v - v_ref, R[:, 0], R[:, 1], w, last])
            expected = np.where(np.isfinite(expected), expected, 0.0).astype(np.float32)
        expected = np.clip(expected, space.low, space.high)
        out = np.empty(19, np.float32)
        finite = observation(out, p, v, q, w, p_ref, v_ref, last, space.low, space.high)
        np.testing.assert_array_equal(out, expected)
        assert finite == bool(np.isfinite(np.concatenate([p, v, w])).all())
        assert out in space


def test_an_estimator_reporting_plain_lists_flies_too():
    """The compiled step code reads float64 arrays; an estimate made of lists (or float32) is converted."""
    from toa5g.estimators import StateEstimate

    class Lists:
        def __init__(self, initial):
            self._inner = Eskf(initial, EskfConfig())

        def process(self, message):
            self._inner.process(message)

        def estimate(self):
            s = self._inner.estimate()
            return StateEstimate(s.t, s.p_WB.tolist(), s.q_WB.astype(np.float32), list(s.v_WB), s.b_g.tolist(),
                                 tuple(s.b_a), s.cov)

    runs = {}
    for name, factory in (("lists", Lists), ("arrays", lambda initial: Eskf(initial, EskfConfig()))):
        env = gym.make("ToA5GHover-v0", estimator=factory, episode_s=1.0)
        obs, _ = env.reset(seed=3)
        for _ in range(50):
            obs, _, terminated, _, info = env.step(np.zeros(4, dtype=np.float32))
        runs[name] = obs, info["estimate"]["p_WB"]
        assert not terminated and info["estimate"]["p_WB"].dtype == np.float64
    np.testing.assert_allclose(runs["lists"][0], runs["arrays"][0], atol=1e-5)  # float32 q: close, not equal
    np.testing.assert_allclose(runs["lists"][1], runs["arrays"][1], atol=1e-5)


def test_ground_truth_reaches_only_estimators_that_ask_for_it():
    """The env sends GroundTruth messages only to estimators declaring ``uses_ground_truth`` (the truth
    baseline); a real estimator sees IMU samples and ranges only."""
    from toa5g.estimators import GroundTruth, ImuSample
    from toa5g.radio import RangeMeasurement

    class Recorder(Eskf):
        def __init__(self, initial):
            super().__init__(initial)
            self.kinds = set()

        def process(self, message):
            self.kinds.add(type(message))
            super().process(message)

    class TruthHungry(Recorder):
        uses_ground_truth = True

    for cls, expected in ((Recorder, {ImuSample, RangeMeasurement}),
                          (TruthHungry, {ImuSample, RangeMeasurement, GroundTruth})):
        env = gym.make("ToA5GHover-v0", estimator=cls, episode_s=1.0)
        env.reset(seed=0)
        for _ in range(30):
            env.step(np.zeros(4, dtype=np.float32))
        assert env.unwrapped._estimator.kinds == expected, cls.__name__


def test_rgb_array_render():
    env = gym.make("ToA5GHover-v0", render_mode="rgb_array", episode_s=1.0)
    env.reset(seed=0)
    try:
        frame = env.render()
    except Exception as exc:  # no OpenGL context on this machine
        pytest.skip(f"no GL for offscreen rendering: {exc}")
    assert frame.shape == (240, 320, 3) and frame.dtype == np.uint8 and frame.std() > 0
    env.close()


def _track_errors(env) -> tuple[list[float], bool, dict]:
    """Hold the reference (setpoint action 0) for a whole episode: distances to it, terminated, last info."""
    env.reset(seed=0)
    errs = []
    while True:
        _, _, terminated, truncated, info = env.step(np.zeros(4, dtype=np.float32))
        errs.append(np.linalg.norm(info["truth"]["p_WB"] - env.unwrapped.reference(info["t"])[0]))
        if terminated or truncated:
            return errs, terminated, info


def test_track_env_passes_the_checker_and_follows_its_reference():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(gym.make("ToA5GTrack-v0", episode_s=2.0).unwrapped, skip_render_check=True)
        env = gym.make("ToA5GTrack-v0", estimator="truth", episode_s=20.0)  # the passive checker runs too
        errs, terminated, _ = _track_errors(env)
    assert not terminated and len(errs) == 2000
    assert np.sqrt(np.mean(np.square(errs[500:]))) < 0.05  # measured 0.027 m on the built-in Lissajous


def test_track_env_follows_a_euroc_ground_truth(sequences):
    folder, gt = sequences["V1_01_easy"]
    env = gym.make("ToA5GTrack-v0", reference=str(folder), ground_truth=str(gt), estimator="eskf", episode_s=20.0)
    errs, terminated, info = _track_errors(env)
    assert not terminated, info["reason"]
    assert np.sqrt(np.mean(np.square(errs[500:]))) < 0.6  # the ESKF's own error dominates (see the note)


def test_imu_profile_vibration_and_start_distribution_kwargs(euroc_dir):
    from toa5g.env import ToA5GHoverEnv, VibrationModel, load_sensor_yaml

    yaml = euroc_dir / "V1_03_difficult/mav0/imu0/sensor.yaml"
    env = ToA5GHoverEnv(estimator="truth", imu=str(yaml), vibration=False, start_offset_m=(0.5, 0.0, 0.0))
    _, info = env.reset(seed=4)
    start = info["truth"]["p_WB"] - env.target
    assert start[1] == 0.0 and start[2] == 0.0 and 0 < abs(start[0]) <= 0.5
    assert env._imu_model.vibration is None and env._imu_model.profile == load_sensor_yaml(yaml)
    quiet = ToA5GHoverEnv(estimator="truth", vibration=VibrationModel(gyro_hf_std=(1e-3,) * 3))
    assert quiet._imu_model.vibration.gyro_hf_std == (1e-3,) * 3
    with pytest.raises(ValueError, match="start_offset_m"):
        ToA5GHoverEnv(start_offset_m=-1.0)
    with pytest.raises(TypeError, match="ImuProfile"):
        ToA5GHoverEnv(imu=42)
    with pytest.raises(TypeError, match="estimator_options"):
        ToA5GHoverEnv(estimator=lambda initial: None, estimator_options={"gate_chi2": 9})


def test_signal_radio_in_the_loop():
    from toa5g.env import ToA5GHoverEnv
    from toa5g.radio import Blockage, ChannelModel

    def fly(**kwargs):
        env = ToA5GHoverEnv(estimator="eskf", radio="signal", episode_s=3.0, **kwargs)
        env.reset(seed=5)
        errs, n_ranges = [], 0
        while True:
            _, _, terminated, truncated, info = env.step(np.zeros(4, np.float32))
            errs.append(info["position_error_m"])
            n_ranges += int(info["ranges"]["valid"].sum())
            if terminated or truncated:
                return np.array(errs), n_ranges, terminated

    errs, n_ranges, terminated = fly(detector="refined")
    assert not terminated and n_ranges == 5 * 15  # 5 BS at 5 Hz over 3 s
    assert np.sqrt(np.mean(errs[100:] ** 2)) < 0.1  # refined ToA on mmMAGIC channels: cm-level ranges
    assert np.array_equal(fly(detector="refined")[0], errs)  # same seed, same flight
    blocked, _, _ = fly(detector="refined", channel_model=ChannelModel(scenario="mmmagic",
                                                                       blockage=Blockage(rate_per_s=2.0)))
    assert not np.array_equal(blocked, errs)
    with pytest.raises(ValueError, match="radio='signal'"):
        ToA5GHoverEnv(radio="quantized", detector="refined")


def test_info_carries_the_estimator_covariance_and_health():
    from toa5g.env import ToA5GHoverEnv

    env = ToA5GHoverEnv(estimator="eskf", episode_s=1.0)
    env.reset(seed=0)
    for _ in range(30):
        _, _, _, _, info = env.step(np.zeros(4, np.float32))
    cov = info["estimate"]["position_cov"]
    assert cov.shape == (3, 3) and np.allclose(cov, cov.T)
    assert info["position_sigma_m"] == pytest.approx(float(np.sqrt(np.trace(cov))))
    health = info["estimator_health"]
    assert health["rejected_ranges"] == 0 and health["nis_last"] > 0  # two range epochs have been fused
    truth = ToA5GHoverEnv(estimator="truth", episode_s=1.0)
    truth.reset(seed=0)
    info = truth.step(np.zeros(4, np.float32))[4]
    assert not info["estimate"]["position_cov"].any() and info["estimator_health"]["nis_last"] == 0.0  # none: zeros
    assert info["estimator_health"]["rejected_ranges"] == -1 and info["position_sigma_m"] == 0.0  # not counted


def test_bad_scales_and_configs_fail_at_construction_and_a_finished_episode_refuses_to_step():
    for kwargs, message in (({"setpoint_range_m": float("nan")}, r"setpoint_range_m: expected a finite number > 0"),
                            ({"max_rate_radps": 0.0}, r"max_rate_radps: expected a finite number > 0"),
                            ({"dynamics": "bogus"}, "dynamics must be a DynamicsConfig"),
                            ({"range_rate_hz": 0}, "rate_hz")):
        with pytest.raises((ValueError, TypeError), match=message):
            gym.make("ToA5GHover-v0", **kwargs)
    env = gym.make("ToA5GHover-v0", estimator="truth", episode_s=0.05)
    env.reset(seed=0)
    truncated = False
    while not truncated:
        *_, truncated, _ = env.step(np.zeros(4, np.float32))
    with pytest.raises(RuntimeError, match=r"the episode has ended \(time limit\); call reset\(\)"):
        env.unwrapped.step(np.zeros(4, np.float32))
    env.reset(seed=1)
    env.step(np.zeros(4, np.float32))  # a new episode steps again


def test_the_env_filter_starts_from_its_imus_own_bias_spread():
    """The envs' simulated IMU draws its biases with ``ImuNoiseModel``'s spreads and declares them; their estimator
    takes them as its bias priors, unless told otherwise."""
    from toa5g.env import ImuNoiseModel

    model = ImuNoiseModel()
    env = gym.make("ToA5GHover-v0", episode_s=0.2)
    env.reset(seed=0)
    config = env.unwrapped._estimator.config
    assert (config.sigma_ba0_mps2, config.sigma_bg0_radps) == (model.accel_bias0_sigma, model.gyro_bias0_sigma)
    env = gym.make("ToA5GHover-v0", episode_s=0.2, estimator_options={"sigma_ba0_mps2": 0.3})
    env.reset(seed=0)
    assert env.unwrapped._estimator.config.sigma_ba0_mps2 == 0.3
