"""The native batched vector env (``vectorization_mode="vector_entry_point"``): the same episodes as the single
envs, bit for bit, through autoresets; its compiled batch kernels and ring-buffer rest test; bad input."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import toa5g  # noqa: F401  (registers the environments)
from toa5g.env import ToA5GVectorEnv
from toa5g.estimators import RestDetector
from toa5g.estimators._kernels import eskf_propagate, eskf_propagate_batch, rest_spreads, ring_put
from toa5g.estimators._stationary import RingRestDetector


def _episodes(mode: str, env_id: str, n: int, actions: np.ndarray, seed: int, **kwargs) -> list[tuple]:
    """The whole run of ``mode`` (``batched``: the batched arrays even for few vehicles)."""
    if mode == "batched":
        envs = ToA5GVectorEnv(n, "track" if "Track" in env_id else "hover", batch_from=1, **kwargs)
    else:
        envs = gym.make_vec(env_id, num_envs=n, vectorization_mode=mode, **kwargs)
    out = [envs.reset(seed=seed)]
    for a in actions:
        out.append(envs.step(a))
    envs.close()
    return out


def _differences(a, b, path: str = "") -> list[str]:
    """Where two (nested) infos / results differ at all."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        return [d for key in a for d in _differences(a[key], b[key], f"{path}/{key}")]
    if isinstance(a, tuple):
        return [d for k, (x, y) in enumerate(zip(a, b, strict=True)) for d in _differences(x, y, f"{path}[{k}]")]
    a, b = np.asarray(a), np.asarray(b)
    same = a.dtype == b.dtype and a.shape == b.shape and (
        list(a) == list(b) if a.dtype == object else a.tobytes() == b.tobytes())
    return [] if same else [path]


@pytest.mark.parametrize(("env_id", "kwargs"), [
    ("ToA5GHover-v0", {"estimator": "eskf", "radio": "quantized"}),
    ("ToA5GHover-v0", {"estimator": "eskf", "measurement": "pseudorange", "action": "ctbr"}),
    ("ToA5GTrack-v0", {"estimator": "truth", "reference": "builtin:figure8", "observation": "truth"}),
    ("ToA5GHover-v0", {"estimator": "ekf", "deployment": "factory", "action": "motors"}),
])
def test_batched_vehicles_reproduce_single_envs(env_id, kwargs):
    """Vehicle i of the batch, reset with seed s, is ``SyncVectorEnv``'s sub-env i (the single env seeded s + i):
    observations, rewards, terminations, truncations and every info entry equal BIT FOR BIT at every step, through
    several next-step autoresets (1 s episodes; the batched ESKF, the batched truth, and an estimator that runs per
    vehicle)."""
    n, steps = 3, 260
    actions = np.random.default_rng(5).uniform(-0.3, 0.3, (steps, n, 4)).astype(np.float32)
    if kwargs.get("action") == "motors":
        actions = actions * 0.1 + 0.1  # about hover thrust
    batched = _episodes("batched", env_id, n, actions, 11, episode_s=1.0, **kwargs)
    single = _episodes("sync", env_id, n, actions, 11, episode_s=1.0, **kwargs)
    ends = sum(int((r[2] | r[3]).sum()) for r in single[1:])
    assert ends >= 2 * n  # the comparison crossed autoresets
    for k, (x, y) in enumerate(zip(batched, single, strict=True)):
        assert not _differences(x, y), (k, _differences(x, y))


def test_crashing_vehicles_stay_within_1e9_of_single_envs():
    """Rotor thrusts below hover make every vehicle fall onto the floor: where several touch it in one block, its
    contact solver works on them together, so the crash step may differ by rounding (never more than 1e-9)."""
    n, steps = 4, 300
    rng = np.random.default_rng(2)
    actions = (rng.uniform(-0.75, -0.6, (steps, n, 1)) + rng.uniform(-0.01, 0.01, (steps, n, 4))).astype(np.float32)
    kwargs = {"estimator": "eskf", "action": "motors", "episode_s": 2.0}
    batched = _episodes("batched", "ToA5GHover-v0", n, actions, 3, **kwargs)
    single = _episodes("sync", "ToA5GHover-v0", n, actions, 3, **kwargs)
    crashes = sum(int(((r[4]["reason"] == "crashed") & r[2]).sum()) for r in single[1:])
    assert crashes >= 3
    for (o1, *rest1), (o2, *rest2) in zip(batched, single, strict=True):
        np.testing.assert_allclose(o1, o2, rtol=0, atol=1e-9)
        if rest1 and len(rest1) == 4:  # a step: (reward, terminated, truncated, info)
            np.testing.assert_allclose(rest1[0], rest2[0], rtol=0, atol=1e-9)
            assert np.array_equal(rest1[1], rest2[1]) and np.array_equal(rest1[2], rest2[2])
            np.testing.assert_allclose(rest1[3]["truth"]["p_WB"], rest2[3]["truth"]["p_WB"], rtol=0, atol=1e-9)


def test_vector_entry_point_spaces_info_layout_and_bad_input():
    envs = gym.make_vec("ToA5GHover-v0", num_envs=5, vectorization_mode="vector_entry_point", episode_s=0.2)
    assert isinstance(envs.unwrapped, ToA5GVectorEnv)
    obs, info = envs.reset(seed=0)
    assert obs.shape == (5, 19) and envs.observation_space.contains(obs)
    assert info["ranges"]["range_m"].shape == (5, 1, 5) and info["_ranges"].all() and info["reason"].dtype == object
    for _ in range(45):  # through the 20-step time limit and its autoreset
        obs, reward, *_ = envs.step(envs.action_space.sample() * 0.1)
        assert obs.shape == (5, 19) and reward.shape == (5,) and envs.observation_space.contains(obs)
    bad = np.zeros((5, 4), np.float32)
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="vehicle 3"):
        envs.step(bad)
    with pytest.raises(ValueError, match=r"\(5, 4\)"):
        envs.step(np.zeros(4))
    with pytest.raises(ValueError, match="vectorization_mode='sync'"):
        ToA5GVectorEnv(2, record_path="run.rrd")
    with pytest.raises(ValueError, match="render_mode"):
        ToA5GVectorEnv(2, render_mode="human")
    with pytest.raises(ValueError, match="num_envs"):
        ToA5GVectorEnv(0)
    with pytest.raises(TypeError, match="Did you mean 'estimator'"):  # the single env and the batched one
        gym.make_vec("ToA5GHover-v0", num_envs=4, vectorization_mode="vector_entry_point", estimater="eskf")
    with pytest.raises(TypeError, match="Did you mean 'reference'"):
        gym.make("ToA5GTrack-v0", referense="builtin:circle")
    assert envs.spec.max_episode_steps == 20  # as the single env's spec: its episode's length in steps
    with pytest.raises(RuntimeError, match="reset"):
        ToA5GVectorEnv(1).step(np.zeros((1, 4)))
    with pytest.raises(ValueError, match="seed"):
        envs.reset(seed=1.5)
    envs.reset(seed=np.int64(4))
    for cap, ends_at in ((7, 7), (150, 100), (-1, 100)):  # the caller's cap on top of the env's own 1 s limit
        capped = gym.make_vec("ToA5GHover-v0", num_envs=2, vectorization_mode="vector_entry_point", episode_s=1.0,
                              max_episode_steps=cap)
        capped.reset(seed=0)
        truncated = [capped.step(np.zeros((2, 4)))[3] for _ in range(ends_at)]
        assert truncated[-1].all() and not any(t.any() for t in truncated[:-1]), cap
    with pytest.raises(ValueError, match="max_episode_steps"):
        ToA5GVectorEnv(1, max_episode_steps=0)


def test_batched_filters_may_differ_in_their_noise_densities():
    """A user factory whose filters differ (here: the gyro density per call) is batched all the same: each row
    propagates with its own densities, as alone."""
    from toa5g.estimators import make_estimator

    def factory_for_mode():
        calls = []

        def factory(initial):
            calls.append(1)
            return make_estimator("eskf", initial, gyro_noise_density=1e-3 * len(calls))
        return factory

    actions = np.random.default_rng(1).uniform(-0.3, 0.3, (120, 3, 4)).astype(np.float32)
    batched = _episodes("batched", "ToA5GHover-v0", 3, actions, 2, episode_s=0.5,
                        estimator=factory_for_mode())
    single = _episodes("sync", "ToA5GHover-v0", 3, actions, 2, episode_s=0.5, estimator=factory_for_mode())
    for k, (x, y) in enumerate(zip(batched, single, strict=True)):
        assert not _differences(x, y), (k, _differences(x, y))


def test_few_vehicles_step_as_alone_with_the_same_results():
    """Below ``batch_from`` (3) vehicles each steps through its own single env: the same results as the batched
    arrays, bit for bit."""
    actions = np.random.default_rng(4).uniform(-0.3, 0.3, (150, 2, 4)).astype(np.float32)
    each = _episodes("vector_entry_point", "ToA5GHover-v0", 2, actions, 6, episode_s=0.6, max_episode_steps=50)
    batched = _episodes("batched", "ToA5GHover-v0", 2, actions, 6, episode_s=0.6, max_episode_steps=50)
    assert sum(int((r[2] | r[3]).sum()) for r in each[1:]) >= 4
    for k, (x, y) in enumerate(zip(each, batched, strict=True)):
        assert not _differences(x, y), (k, _differences(x, y))


def test_batched_propagation_is_the_single_kernel_row_by_row():
    rng = np.random.default_rng(0)
    n = 5
    x = rng.normal(size=(n, 16))
    x[:, :4] /= np.linalg.norm(x[:, :4], axis=1, keepdims=True)
    R = np.stack([np.eye(3)] * n) + 0.01 * rng.normal(size=(n, 3, 3))
    A = rng.normal(size=(n, 15, 15))
    P = A @ A.transpose(0, 2, 1)
    phi = np.stack([np.eye(15)] * n)
    w, a, dt = rng.normal(size=(n, 3)), rng.normal(size=(n, 3)), rng.uniform(0.001, 0.01, n)
    qc = rng.uniform(0, 1e-3, (n, 15))
    mode = np.array([0, 1, 3, 7, 7], np.uint8)
    expected = [arr.copy() for arr in (x, R, P, phi)]
    for i in range(n):
        if mode[i]:
            eskf_propagate(expected[0][i], expected[1][i], expected[2][i] if mode[i] & 2 else None,
                           expected[3][i] if mode[i] & 4 else None, w[i], a[i], float(dt[i]), qc[i], -9.81)
    eskf_propagate_batch(x, R, P, phi, w, a, dt, mode, qc, -9.81)
    for got, want in zip((x, R, P, phi), expected, strict=True):
        assert got.tobytes() == want.tobytes()
    with pytest.raises(TypeError, match="mode"):
        eskf_propagate_batch(x, R, P, phi, w, a, dt, mode.astype(float), qc, -9.81)


def test_ring_rest_detector_answers_as_the_detector_alone():
    """The same IMU stream (quiet, then vibrating, then quiet again) into a ``RestDetector`` (its own ring, grown
    from 128 rows as the 1.2 s window needs) and a row of a shared ring: the same answer at every epoch, arming
    included; the compiled window statistics (``rest_spreads``) are NumPy's on the window's samples."""
    rng = np.random.default_rng(1)
    t = np.arange(600) * 0.005
    scale = np.where((t > 0.8) & (t < 1.6), 0.5, 0.001)[:, None]
    w, a = rng.normal(size=(600, 3)) * scale * 0.1, rng.normal(size=(600, 3)) * scale + [0, 0, 9.81]
    window = 1.2
    alone = RestDetector(window)
    alone._ring = np.zeros((128, 7))
    ring, count = np.zeros((2, 300, 7)), np.zeros(2, np.int64)
    batched = RingRestDetector(RestDetector(window), ring, count, 1)
    answers = []
    for k in range(600):
        alone.add(t[k], w[k], a[k])
        if count[1] == 0:
            batched._t_first = float(t[k])
        ring[1, count[1] % 300] = [t[k], *w[k], *a[k]]
        count[1] += 1
        if k % 40 == 39:
            answers.append((alone.at_rest(), batched.at_rest()))
            assert answers[-1][0] == answers[-1][1] and alone.armed == batched.armed
            inside = np.flatnonzero(t[: k + 1] >= t[k] - window)
            stats = rest_spreads(alone._ring, alone._count, window)
            expected = (len(inside), t[inside][0], t[k], np.linalg.norm(np.diff(a[inside], axis=0).std(axis=0))
                        / np.sqrt(2), np.linalg.norm(a[inside].std(axis=0)), np.linalg.norm(w[inside].std(axis=0)))
            np.testing.assert_allclose(stats, expected, rtol=1e-9)
            assert rest_spreads(ring[1], int(count[1]), window) == stats
    assert {x for x, _ in answers} == {True, False} and len(alone._ring) == 256
    assert rest_spreads(np.zeros((4, 7)), 9, 1e3)[0] == -1  # a window the ring cannot hold
    with pytest.raises(TypeError, match="float64"):
        ring_put(np.zeros((4, 7), np.float32), 0, 0.0, np.zeros(3), np.zeros(3), 1.0)


def test_rgb_array_renders_one_frame_per_vehicle():
    """Each vehicle's frame is the single env's view of it (drawn at the step's end state, where the single env
    draws MuJoCo's kinematics of its last physics step's start: within a few grey levels)."""
    kwargs = {"render_mode": "rgb_array", "episode_s": 1.0, "start_offset_m": 1.5}
    batched = ToA5GVectorEnv(3, batch_from=1, **kwargs)
    single = gym.make_vec("ToA5GHover-v0", num_envs=3, vectorization_mode="sync", **kwargs)
    for envs in (batched, single):
        envs.reset(seed=8)
        for _ in range(5):
            envs.step(np.zeros((3, 4), np.float32))
    frames, expected = batched.render(), single.render()
    assert len(frames) == 3 and all(f.shape == (240, 320, 3) and f.dtype == np.uint8 for f in frames)
    for f, g in zip(frames, expected, strict=True):
        assert np.abs(f.astype(int) - g.astype(int)).mean() < 2.0
    assert np.abs(frames[0].astype(int) - frames[1].astype(int)).mean() > 0.01  # the vehicles are apart


def test_fleet_skips_collision_detection_only_where_nothing_can_be_touched():
    """``Clearance``: clear in free flight, not near the floor, an obstacle or when fast towards one; and a fleet
    vehicle flying into a factory wall touches it at the same step, at the same place, as the vehicle alone (its
    block's collision detection is back on in time), while its neighbour hovers clear."""
    import mujoco

    from toa5g.env._dynamics import QuadrotorDynamics, QuadrotorFleet
    from toa5g.radio import get_deployment

    site = get_deployment("factory")
    fleet = QuadrotorFleet(2, None, site, 8)
    clearance = fleet._clearance
    p = np.array([[0.0, 0.0, 1.5], [0.0, 0.0, 0.2], [0.0, 2.45, 1.5], [0.0, 0.0, 1.5]])
    v = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, -70.0]])
    assert clearance.clear(p, v, 0.02).tolist() == [True, False, False, False]

    alone = QuadrotorDynamics(None, site)
    hover = np.full(4, alone.mass * 9.81 / 4)
    fleet = QuadrotorFleet(2, None, site, 8)
    starts = [(np.array([0.0, 1.5, 1.5]), np.array([0.0, 3.0, 0.0])), (np.array([2.0, 0.0, 1.5]), np.zeros(3))]
    for i, (p0, v0) in enumerate(starts):
        alone.reset_state(p0, np.array([1.0, 0, 0, 0]), v0)
        fleet.set_state(i, alone)
    alone.reset_state(*starts[0][:1], np.array([1.0, 0, 0, 0]), starts[0][1])
    skipped = 0
    for step in range(200):
        fleet.advance(np.tile(hover, (2, 1)), 5)
        alone.advance(hover, 5)
        skipped += bool(fleet.blocks[0][0].opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT)
        p_alone = alone.state()[0]
        assert fleet.in_contact()[0] == alone.in_contact(), step
        if alone.in_contact():
            np.testing.assert_allclose(fleet.p[0], p_alone, rtol=0, atol=1e-9)
            break
        np.testing.assert_array_equal(fleet.p[0], p_alone)
    else:
        raise AssertionError("the vehicle never reached the wall")
    assert not fleet.in_contact()[1] and skipped >= 20  # the block skipped collisions while far from the wall
