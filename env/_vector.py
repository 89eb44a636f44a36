"""A native batched vector env: N vehicles of ``ToA5GHover-v0`` / ``ToA5GTrack-v0`` stepped per call.

``gym.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point", **kwargs)`` builds it (the ids' vector
entry point). Observations, actions, rewards, terminations, truncations and ``info`` have the meaning and layout
of ``SyncVectorEnv`` over the single env with the same kwargs (``info``: the single env's keys, each stacked over
the vehicles, with Gymnasium's ``_key`` masks), with Gymnasium's next-step autoreset: the step after a vehicle's
episode ends resets it (its action is ignored; reward 0, not terminated, not truncated, its reset observation and
info). ``reset(seed=s)`` seeds vehicle i with s + i, as ``SyncVectorEnv`` does, so vehicle i reproduces
``gym.make(id, **kwargs)`` reset with seed s + i, BIT FOR BIT, through autoresets (test:
``test_batched_vehicles_reproduce_single_envs``) — while no vehicle touches anything: the contact solver works
on the contacts of a block of vehicles together (``QuadrotorFleet``), so the step a vehicle crashes on may differ
by rounding (measured up to 4e-14), and a touch ends the episode.

Per call, with no Python loop over the vehicles: the control law and mixer (``geometric_thrusts_batch``), the
physics (``QuadrotorFleet``: blocks of vehicles in one MuJoCo model each), the IMU noise (drawn per vehicle at its
reset, as alone, then indexed), the ESKF's IMU steps (``BatchedEskf``) and the ``truth`` estimator, the
observation (``observation_batch``), reward, termination and ``info``. Per vehicle, in Python, as alone: resets,
range epochs (5 Hz by default: the radio, the measurement layer and the estimator's range updates), the ``ctbr``
action's mixer, gusts, and every other estimator (``graph``, ``ekf``, your own objects) at every IMU sample.
Not supported here (use ``SyncVectorEnv``, ``vectorization_mode="sync"``): ``record_path`` and ``export_dir``;
``render_mode="rgb_array"`` renders one frame per vehicle. With fewer than ``batch_from`` (3) vehicles, where the
batched arrays' fixed cost per call does not pay, each vehicle steps through its own single env instead (the same
results, bit for bit).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time
from types import SimpleNamespace
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from toa5g.estimators import GroundTruth, ImuSample
from toa5g.estimators._batched import BatchedEskf
from toa5g.estimators._eskf import TruthEstimator
from toa5g.estimators._kernels import geometric_thrusts_batch, observation_batch

from ._dynamics import QuadrotorFleet
from ._gym import _COS_MAX_TILT, IMU_RATE_HZ, MAX_TILT_DEG, ToA5GHoverEnv, ToA5GTrackEnv, check_keywords

_ESKF, _TRUTH, _OTHER = 0, 1, 2  # how a vehicle's estimator runs: batched ESKF, batched truth, its own process()


class ToA5GVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` vehicles of the env ``env_class`` (``hover`` or ``track``) built with ``**kwargs`` (see the
    module docstring). ``max_episode_steps``: a cap on each vehicle's episode in control steps (as
    ``gym.make``'s ``TimeLimit``); ``block_size``: vehicles per MuJoCo model (``QuadrotorFleet``); ``batch_from``:
    with fewer vehicles, each steps through its own single env (faster there than the batched arrays, whose
    per-call cost is fixed; the same semantics)."""

    metadata: ClassVar[dict[str, Any]] = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": ["rgb_array"],
                                          "render_fps": ToA5GHoverEnv.metadata["render_fps"]}

    def __init__(self, num_envs: int, env_class: str = "hover", max_episode_steps: int | None = None,
                 block_size: int = 8, batch_from: int = 3, **kwargs: Any) -> None:
        if not (isinstance(num_envs, int | np.integer) and num_envs >= 1):
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        for name, value in (("block_size", block_size), ("batch_from", batch_from)):
            if not (isinstance(value, int | np.integer) and value >= 1):
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        render_mode = kwargs.get("render_mode")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        for key in ("record_path", "export_dir"):
            if kwargs.get(key) is not None:
                raise ValueError(f"{key} is not supported by the batched vector env; use gym.make_vec(..., "
                                 f"vectorization_mode='sync') for per-vehicle {key}")
        cls = {"hover": ToA5GHoverEnv, "track": ToA5GTrackEnv}.get(env_class)
        if cls is None:
            raise ValueError(f"env_class must be 'hover' or 'track', got {env_class!r}")
        check_keywords(cls, kwargs, ("num_envs", "max_episode_steps", "block_size", "batch_from"))
        proto = cls(**kwargs)  # checks every value as the single env does
        self.num_envs = n = int(num_envs)
        self._each = n < batch_from  # few vehicles: each steps as alone (the batched arrays cost more there)
        self.vehicles: list[ToA5GHoverEnv] = [proto]
        for _ in range(n - 1):  # the configuration is shared; reset() gives each its own episode state
            env = cls(**kwargs) if self._each else copy.copy(proto)  # (stepping alone: its own physics)
            env._follow = copy.deepcopy(proto._follow)
            self.vehicles.append(env)
        self.single_observation_space, self.single_action_space = proto.observation_space, proto.action_space
        self.observation_space = batch_space(proto.observation_space, n)
        self.action_space = batch_space(proto.action_space, n)
        self.spec = None
        self.render_mode = render_mode
        if max_episode_steps == -1:  # Gymnasium's "no TimeLimit of the caller's"
            max_episode_steps = None
        if max_episode_steps is not None and not (isinstance(max_episode_steps, int | np.integer)
                                                  and max_episode_steps >= 1):
            raise ValueError(f"max_episode_steps must be an integer >= 1 (or None), got {max_episode_steps!r}")
        self.max_episode_steps = proto.max_episode_steps  # the env's own limit; the caller's cap comes on top
        self._cap = None if max_episode_steps is None else int(max_episode_steps)
        self._proto = proto
        self._fleet = None if self._each else QuadrotorFleet(n, proto._dyn.config, proto.deployment, block_size)
        self._eskf = BatchedEskf(n, IMU_RATE_HZ)
        self._kind = np.full(n, _OTHER)
        self._imu_per_control = proto._steps_per_control // proto._steps_per_imu
        # per-vehicle episode state, in arrays
        self._step = np.zeros(n, np.int64)
        self._elapsed = np.zeros(n, np.int64)  # control steps of the episode
        self._k_imu = np.zeros(n, np.int64)
        self._n_imu = np.zeros(n, np.int64)
        self._noise: np.ndarray | None = None  # (n, samples, 6), per vehicle from its reset
        self._bias: np.ndarray | None = None
        self._gyro = np.zeros((n, 3))
        self._last_action = np.zeros((n, 4), np.float32)
        self._est = {key: np.zeros((n, size)) for key, size in (("p", 3), ("q", 4), ("v", 3), ("b_g", 3), ("b_a", 3))}
        self._cov = np.zeros((n, 3, 3))
        self._has_cov = np.zeros(n, bool)
        self._truth_bias = np.zeros((n, 6))
        self._follow_p = np.zeros((n, 3))
        self._follow_v = np.zeros((n, 3))
        self._follow_on = np.zeros(n, bool)
        self._ended = np.zeros(n, bool)
        self._started = False
        self._target = np.broadcast_to(proto.target, (n, 3))
        e, k = proto._epochs_per_step, len(proto.layout)
        self._range_shape = (n, e, k)
        self._obs = np.zeros((n, 19), np.float32)
        self._dt = 1.0 / proto.control_hz
        self._all = np.arange(n)
        self._with_ranges: set[int] = set()  # vehicles whose ``last_ranges`` hold the last step's
        self._uniform = False  # every vehicle's estimator runs the same way (set at reset)
        self._mask = np.ones(n, bool)  # info's ``_key`` masks: every vehicle has every key (one read-only array)
        self._mask.flags.writeable = False
        self.last_step_s = 0.0

    # -- Gymnasium API ------------------------------------------------------------------------
    def reset(self, *, seed: int | list | None = None, options: dict[str, Any] | None = None):
        n = self.num_envs
        if seed is None or isinstance(seed, int | np.integer):
            seeds = [None if seed is None else int(seed) + i for i in range(n)]
            super().reset(seed=None if seed is None else int(seed))
        else:
            seeds = list(seed) if isinstance(seed, list | tuple | np.ndarray) else []
            if len(seeds) != n or any(s is not None and not isinstance(s, int | np.integer) for s in seeds):
                raise ValueError(f"seed: expected an int, None or a list of {n} ints or None, got {seed!r}")
            seeds = [None if s is None else int(s) for s in seeds]
            super().reset()
        infos = [self._reset_vehicle(i, seeds[i], options) for i in range(n)]
        self._uniform = bool((self._kind == self._kind[0]).all())
        self._started = True
        return self._obs.copy(), _stack(infos, n)

    def step(self, actions):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        start = time.perf_counter()
        n = self.num_envs
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != (n, 4):
            raise ValueError(f"actions must be a ({n}, 4) array of numbers in [-1, 1], got shape {a.shape}")
        restart = self._ended.copy()
        run = ~restart
        finite = np.isfinite(a).all(axis=1)
        if not finite[run].all():
            i = int(np.flatnonzero(run & ~finite)[0])
            raise ValueError(f"action of vehicle {i} must be 4 finite numbers (clipped to [-1, 1]), got "
                             f"{actions[i]!r}")
        if self._each:
            return self._step_each(a, start)
        a = np.minimum(np.maximum(a, -1.0), 1.0)
        p = self._proto
        thrusts = self._thrusts(a)
        thrusts[~np.isfinite(thrusts).all(axis=1)] = 0.0  # a diverged estimate: motors off, the episode ends
        table = {"t": np.zeros(self._range_shape[:2]), "range_m": np.zeros(self._range_shape),
                 "valid": np.zeros(self._range_shape, bool), "los": np.zeros(self._range_shape, bool)}
        rows_in_table = np.zeros(n, np.int64)
        for i in self._with_ranges:  # the last step's ranges are not this step's
            self.vehicles[i].last_ranges, self.vehicles[i].last_true_ranges_m = [], []
        self._with_ranges = set()
        fleet, eskf = self._fleet, self._eskf
        rngs = [v._dyn_rng for v in self.vehicles] if p._dyn.config.gust_sigma_mps > 0 else None
        every = bool(run.all())
        running = self._all if every else np.flatnonzero(run)
        if every and self._uniform:
            by_kind = [running if self._kind[0] == kind else self._all[:0] for kind in (_ESKF, _TRUTH, _OTHER)]
        else:
            by_kind = [running[self._kind[running] == kind] for kind in (_ESKF, _TRUTH, _OTHER)]
        for _ in range(self._imu_per_control):
            epoch = running[self._step[running] % p._steps_per_range == 0]
            for i in epoch.tolist():  # range epochs: the single env's own code, per vehicle
                self._range_epoch(i, table, rows_in_table)
            fleet.advance(thrusts, p._steps_per_imu, rngs)
            self._step[running] += p._steps_per_imu
            t_imu = (self._step - 1) * p._tick_ns * 1e-9
            left = self._k_imu < self._n_imu
            k = np.minimum(self._k_imu, self._n_imu - 1)
            imu = fleet.imu + self._noise[self._all, k]
            w, acc = np.ascontiguousarray(imu[:, :3]), np.ascontiguousarray(imu[:, 3:])
            if every and left.all():  # the common case: every vehicle takes its sample
                sample, kinds = running, by_kind
                self._gyro[:] = w
            else:
                sample = running[left[running]]
                kinds = [rows[left[rows]] for rows in by_kind]
                self._gyro[sample] = w[sample]
            if len(kinds[_ESKF]):
                eskf.imu(kinds[_ESKF], t_imu, w, acc)
            for i in kinds[_OTHER].tolist():
                self.vehicles[i]._estimator.process(ImuSample(float(t_imu[i]), w[i], acc[i]))
            self._k_imu[sample] += 1
            if len(by_kind[_TRUTH]):
                last = np.maximum(self._k_imu - 1, 0)
                self._truth_bias[by_kind[_TRUTH]] = self._bias[by_kind[_TRUTH], last[by_kind[_TRUTH]]]
            for i in by_kind[_OTHER].tolist():
                last = np.maximum(self._k_imu - 1, 0)
                v = self.vehicles[i]
                if v._feed_truth:
                    bias = self._bias[i, last[i]]
                    v._estimator.process(GroundTruth(self._step[i] / p._tick_hz, fleet.p[i].copy(),
                                                     fleet.q[i].copy(), fleet.v[i].copy(), bias[:3], bias[3:]))
        self._elapsed[running] += 1
        self._last_action[running] = a[running].astype(np.float32)
        self._read_estimates(*by_kind, every and self._uniform)
        p_ref, v_ref, _ = self._references(self._step / p._tick_hz)
        obs = self._observe(p_ref, v_ref)
        d_p, d_v = fleet.p - p_ref, fleet.v - v_ref
        terms = {"alive": np.ones(n),
                 "position": -np.sqrt(d_p[:, 0] * d_p[:, 0] + d_p[:, 1] * d_p[:, 1] + d_p[:, 2] * d_p[:, 2]),
                 "velocity": -0.1 * np.sqrt(d_v[:, 0] * d_v[:, 0] + d_v[:, 1] * d_v[:, 1] + d_v[:, 2] * d_v[:, 2]),
                 "action": -0.01 * (a[:, 0] * a[:, 0] + a[:, 1] * a[:, 1] + a[:, 2] * a[:, 2] + a[:, 3] * a[:, 3])}
        reward = ((terms["alive"] + terms["position"]) + terms["velocity"]) + terms["action"]
        reason = self._termination()
        ended = reason != ""
        truncated = ~ended & (self._step >= self.max_episode_steps * p._steps_per_control)
        if self._cap is not None:
            truncated |= self._elapsed >= self._cap
        info = self._info(terms, table, reason)
        reward[restart], ended[restart], truncated[restart] = 0.0, False, False
        if not every:
            info = _unshare(info)
            for i in np.flatnonzero(restart).tolist():  # next-step autoreset: its reset observation and info
                _put(info, self._reset_vehicle(i, None, None), i)
                obs[i] = self._obs[i]
            self._uniform = bool((self._kind == self._kind[0]).all())
        self._ended = ended | truncated
        self.last_step_s = time.perf_counter() - start
        return obs, reward, ended, truncated, info

    def _step_each(self, a: np.ndarray, start: float):
        """``step`` below ``batch_from`` vehicles: each through its own env's ``step`` (the same semantics)."""
        n = self.num_envs
        obs, reward = np.zeros((n, 19), np.float32), np.zeros(n)
        ended, truncated = np.zeros(n, bool), np.zeros(n, bool)
        infos = []
        for i, v in enumerate(self.vehicles):
            if self._ended[i]:  # next-step autoreset
                info = self._reset_vehicle(i, None, None)
                obs[i] = self._obs[i]
            else:
                obs[i], reward[i], ended[i], truncated[i], info = v.step(a[i])
                self._elapsed[i] += 1
                truncated[i] |= self._cap is not None and self._elapsed[i] >= self._cap
            infos.append(info)
        self._ended = ended | truncated
        self.last_step_s = time.perf_counter() - start
        return obs, reward, ended, truncated, _stack(infos, n)

    def render(self) -> tuple[np.ndarray, ...] | None:
        """``render_mode="rgb_array"``: one frame per vehicle (as ``SyncVectorEnv`` gives them), each drawn by the
        single env's renderer with the vehicle's state put in its scene."""
        if self.render_mode != "rgb_array":
            return None
        if self._each:
            return tuple(v.render() for v in self.vehicles)
        proto, fleet = self._proto, self._fleet
        d, m = proto._dyn.data, proto._dyn.model
        frames = []
        for i in range(self.num_envs):  # the copies share the prototype's physics, free between their resets
            d.qpos[proto._dyn._qpos], d.qvel[proto._dyn._qvel] = fleet._qpos[i], fleet._qvel[i]
            mujoco.mj_forward(m, d)
            frames.append(proto.render())
        return tuple(frames)

    @property
    def spec(self):
        """The registry's spec (``gym.make_vec`` sets it), with ``max_episode_steps`` the episodes' length in steps
        (the caller's cap, else the env's own limit, as the single env's spec has it)."""
        return self._spec

    @spec.setter
    def spec(self, value) -> None:
        if value is not None and value.max_episode_steps is None:
            value = dataclasses.replace(value, max_episode_steps=self._cap or self.max_episode_steps)
        self._spec = value

    def close(self, **kwargs: Any) -> None:
        for v in self.vehicles:
            v.close()

    def estimator(self, i: int):
        """Vehicle ``i``'s estimator object (its state brought up to date)."""
        return self._eskf.filter(i) if self._kind[i] == _ESKF else self.vehicles[i]._estimator

    # -- internals ----------------------------------------------------------------------------
    def _reset_vehicle(self, i: int, seed: int | None, options: dict[str, Any] | None) -> dict[str, Any]:
        v = self.vehicles[i]
        obs, info = v.reset(seed=seed, options=options)
        self._elapsed[i] = 0
        self._ended[i] = False
        if self._each:
            self._obs[i] = obs
            return info
        self._fleet.set_state(i, v._dyn)
        if self._noise is None or self._noise.shape[1] < len(v._noise):
            grown = np.zeros((self.num_envs, len(v._noise), 6))
            bias = np.zeros((self.num_envs, len(v._noise), 6))
            if self._noise is not None:
                grown[:, : self._noise.shape[1]], bias[:, : self._noise.shape[1]] = self._noise, self._bias
            self._noise, self._bias = grown, bias
        self._noise[i, : len(v._noise)], self._bias[i, : len(v._bias)] = v._noise, v._bias
        self._n_imu[i], self._k_imu[i], self._step[i] = len(v._noise), 0, 0
        self._gyro[i] = 0.0
        self._last_action[i] = 0.0
        self._follow_on[i] = False
        est = v._estimator
        if self._kind[i] == _ESKF:
            self._eskf.release(i)
        if BatchedEskf.supports(est):
            self._kind[i] = _ESKF
            self._eskf.adopt(i, est)
        elif type(est) is TruthEstimator:
            self._kind[i] = _TRUTH
        else:
            self._kind[i] = _OTHER
        self._take_estimate(i, v._estimate)
        if self._kind[i] == _TRUTH:
            self._truth_bias[i, :3], self._truth_bias[i, 3:] = v._estimate.b_g, v._estimate.b_a
        self._obs[i] = obs
        return info

    def _take_estimate(self, i: int, s) -> None:
        e = self._est
        e["p"][i], e["q"][i], e["v"][i], e["b_g"][i], e["b_a"][i] = s.p_WB, s.q_WB, s.v_WB, s.b_g, s.b_a
        self._has_cov[i] = s.cov is not None
        self._cov[i] = 0.0 if s.cov is None else s.cov[12:15, 12:15]

    def _read_estimates(self, eskf: np.ndarray, truth: np.ndarray, other: np.ndarray, every: bool) -> None:
        """The estimates now of the running vehicles of each kind (``every``: each kind's rows are all vehicles
        or none), into the arrays; the batched kinds from their arrays."""
        e, fleet = self._est, self._fleet
        if len(eskf):
            rows = slice(None) if every else eskf
            x = self._eskf.x[rows]
            e["q"][rows], e["b_g"][rows], e["v"][rows], e["b_a"][rows], e["p"][rows] = (
                x[:, 0:4], x[:, 4:7], x[:, 7:10], x[:, 10:13], x[:, 13:16])
            self._cov[rows] = self._eskf.P[rows, 12:15, 12:15]
        if len(truth):
            rows = slice(None) if every else truth
            e["p"][rows], e["q"][rows], e["v"][rows] = fleet.p[rows], fleet.q[rows], fleet.v[rows]
            e["b_g"][rows], e["b_a"][rows] = self._truth_bias[rows, :3], self._truth_bias[rows, 3:]
        for i in other.tolist():
            self._take_estimate(i, self.vehicles[i]._estimator.estimate())

    def _references(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(p, v, a) references (n, 3) at each vehicle's time ``t`` (n,)."""
        proto = self._proto
        if isinstance(proto, ToA5GTrackEnv):
            k = np.minimum(np.rint(t * proto.control_hz).astype(np.int64), len(proto._ref[0]) - 1)
            return proto._ref[0][k], proto._ref[1][k], proto._ref[2][k]
        zero = np.zeros((self.num_envs, 3))
        return self._target, zero, zero

    def _thrusts(self, a: np.ndarray) -> np.ndarray:
        """(n, 4) rotor thrusts for the actions from the estimates (``ToA5GHoverEnv._thrusts``, batched)."""
        p, e = self._proto, self._est
        dyn = p._dyn
        if p.action_type == "motors":
            return (a + 1.0) * 0.5 * dyn.thrust_max_n
        if p.action_type == "ctbr":  # the rate loop and the mixer's yaw share: the single env's code, per vehicle
            out = np.zeros((self.num_envs, 4))
            for i, v in enumerate(self.vehicles):
                v._gyro = self._gyro[i]
                out[i] = v._thrusts(a[i], SimpleNamespace(b_g=e["b_g"][i]))
            return out
        w_est = self._gyro - e["b_g"]
        t = self._step / p._tick_hz
        p_ref, v_ref, a_ref = self._references(t)
        p_seen = self._follow(e["p"], e["v"])
        out = np.empty((self.num_envs, 4))
        geometric_thrusts_batch(out, p_seen, e["v"], e["q"], np.ascontiguousarray(w_est), p_ref + a[:, :3] *
                                p.setpoint_range_m, np.ascontiguousarray(v_ref), np.ascontiguousarray(a_ref),
                                a[:, 3] * math.pi, p._controller._params, dyn.unmix, dyn.thrust_max_n)
        return out

    def _follow(self, p: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``EstimateFollower`` for every vehicle (the same arithmetic, in arrays)."""
        rate, dt = self._proto._follow.max_rate_mps, self._dt
        finite = np.isfinite((p[:, 0] + p[:, 1] + p[:, 2]) + (v[:, 0] + v[:, 1] + v[:, 2]))
        out = p.copy()
        if rate is None:
            return out
        on = finite & self._follow_on
        pred = self._follow_p + 0.5 * (self._follow_v + v) * dt
        jump = p - pred
        size = np.sqrt(jump[:, 0] * jump[:, 0] + jump[:, 1] * jump[:, 1] + jump[:, 2] * jump[:, 2])
        step = rate * dt
        scale = np.ones(self.num_envs)
        np.divide(step, size, out=scale, where=size > step)
        moved = pred + scale[:, None] * jump
        if on.all():  # the common case: every vehicle follows its estimate
            self._follow_p, self._follow_v = moved, v.copy()
            return moved.copy()
        out[on] = moved[on]
        self._follow_p[finite] = np.where(on[finite, None], moved[finite], p[finite])
        self._follow_v[finite] = v[finite]
        self._follow_on = finite
        return out

    def _observe(self, p_ref: np.ndarray, v_ref: np.ndarray) -> np.ndarray:
        """The observations (``ToA5GHoverEnv._observe``, batched) against the references now."""
        proto, e, fleet = self._proto, self._est, self._fleet
        if proto.observation_type == "truth":
            p, q, v, w = fleet.p, fleet.q, fleet.v, fleet.w
        else:
            p, q, v, w = e["p"], e["q"], e["v"], self._gyro - e["b_g"]
        observation_batch(self._obs, np.ascontiguousarray(p), np.ascontiguousarray(v), np.ascontiguousarray(q),
                          np.ascontiguousarray(w), np.ascontiguousarray(p_ref), np.ascontiguousarray(v_ref),
                          self._last_action, proto._obs_low, proto._obs_high)
        return self._obs.copy()

    def _range_epoch(self, i: int, table: dict[str, np.ndarray], rows: np.ndarray) -> None:
        v = self.vehicles[i]
        v._step = int(self._step[i])
        zs, truths = v._range_epoch(self._fleet.p[i].copy())
        if i not in self._with_ranges:  # this step's ranges, as the single env keeps them (``last_ranges``)
            self._with_ranges.add(i)
            v.last_ranges, v.last_true_ranges_m = [], []
        v.last_ranges += zs
        v.last_true_ranges_m += truths
        if self._kind[i] == _ESKF:
            self._eskf.process(i, *zs)
        else:
            for z in zs:
                v._estimator.process(z)
        if zs:
            row = int(rows[i])
            table["t"][i, row] = zs[0].t
            for z in zs:
                table["range_m"][i, row, z.bs_id], table["valid"][i, row, z.bs_id] = z.range, True
                table["los"][i, row, z.bs_id] = z.los is not False
            rows[i] += 1

    def _termination(self) -> np.ndarray:
        """(n,) each vehicle's reason to end ("" to go on), as ``ToA5GHoverEnv._termination``."""
        e, fleet = self._est, self._fleet
        ep, eq = e["p"], e["q"]
        x0, y0, z0, x1, y1, z1 = self._proto._room
        reason = np.full(self.num_envs, "", dtype=object)
        finite = np.isfinite(ep[:, 0] + ep[:, 1] + ep[:, 2]) & np.isfinite(eq[:, 0] + eq[:, 1] + eq[:, 2] + eq[:, 3])
        far = ~((x0 - 3.0 < ep[:, 0]) & (ep[:, 0] < x1 + 3.0) & (y0 - 3.0 < ep[:, 1]) & (ep[:, 1] < y1 + 3.0)
                & (z0 - 3.0 < ep[:, 2]) & (ep[:, 2] < z1 + 3.0))
        p, q = fleet.p, fleet.q
        crashed = (p[:, 2] < z0 + 0.05) | fleet.in_contact()
        w, qx, qy, qz = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
        cos_tilt = 1.0 - 2.0 * (qx * qx + qy * qy) / (w * w + qx * qx + qy * qy + qz * qz)
        tilted = cos_tilt < _COS_MAX_TILT
        left = ~((x0 <= p[:, 0]) & (p[:, 0] <= x1) & (y0 <= p[:, 1]) & (p[:, 1] <= y1)) | (p[:, 2] > z1)
        if not (left | tilted | crashed | far | ~finite).any():
            return reason
        for i in np.flatnonzero(left).tolist():  # the checks in the single env's order: the first that holds
            reason[i] = "left the room"
        for i in np.flatnonzero(tilted).tolist():
            reason[i] = f"tilt {math.degrees(math.acos(max(float(cos_tilt[i]), -1.0))):.0f} deg > {MAX_TILT_DEG:g}"
        reason[crashed] = "crashed"
        reason[far] = "estimator diverged (estimate far outside the room)"
        reason[~finite] = "estimator diverged (non-finite estimate)"
        return reason

    def _info(self, terms: dict[str, np.ndarray], table: dict[str, np.ndarray], reason: np.ndarray
              ) -> dict[str, Any]:
        n, e, fleet = self.num_envs, self._est, self._fleet
        cov = np.where(self._has_cov[:, None, None], self._cov, 0.0)
        err = e["p"] - fleet.p
        error = np.sqrt(err[:, 0] * err[:, 0] + err[:, 1] * err[:, 1] + err[:, 2] * err[:, 2])
        sigma = np.where(self._has_cov, np.sqrt((cov[:, 0, 0] + cov[:, 1, 1]) + cov[:, 2, 2]), 0.0)
        rejected = np.zeros(n, np.int64)
        nis = np.zeros(n)
        batched = self._kind == _ESKF
        rejected[batched], nis[batched] = self._eskf.n_rejected[batched], self._eskf.nis_last[batched]
        for i in np.flatnonzero(~batched).tolist():
            est = self.vehicles[i]._estimator
            rejected[i] = int(getattr(est, "n_rejected", -1))
            nis_i = getattr(est, "nis", None)
            nis[i] = float(nis_i[-1]) if nis_i else 0.0
        sections = {
            "t": self._step / self._proto._tick_hz,
            "truth": {"p_WB": fleet.p.copy(), "q_WB": fleet.q.copy(), "v_WB": fleet.v.copy(), "w_WB_B": fleet.w.copy()},
            "estimate": {"p_WB": e["p"].copy(), "q_WB": e["q"].copy(), "v_WB": e["v"].copy(), "b_g": e["b_g"].copy(),
                         "b_a": e["b_a"].copy(), "position_cov": cov},
            "estimator_health": {"rejected_ranges": rejected, "nis_last": nis},
            "position_sigma_m": sigma, "position_error_m": np.where(np.isfinite(error), error, np.inf),
            "ranges": table, "reward_terms": terms, "reason": reason}
        return _masked(sections, self._mask)


def _masked(section: dict[str, Any], mask: np.ndarray) -> dict[str, Any]:
    """A dict of stacked values with Gymnasium's ``_key`` masks (as ``VectorEnv._add_info`` lays them out; every
    mask is the same read-only all-True array)."""
    out: dict[str, Any] = {}
    for key, value in section.items():
        out[key] = _masked(value, mask) if isinstance(value, dict) else value
        out[f"_{key}"] = mask
    return out


def _unshare(info: dict[str, Any]) -> dict[str, Any]:
    """``info`` with writable masks of its own (before reset vehicles' entries go in)."""
    return {key: _unshare(value) if isinstance(value, dict) else (value.copy() if key.startswith("_") else value)
            for key, value in info.items()}


def _stack(infos: list[dict[str, Any]], n: int) -> dict[str, Any]:
    """The vehicles' single-env infos, stacked as ``SyncVectorEnv`` stacks them."""
    out: dict[str, Any] = {}
    for i, info in enumerate(infos):
        _put(out, info, i, n)
    return out


def _put(out: dict[str, Any], info: dict[str, Any], i: int, n: int | None = None) -> None:
    """Vehicle ``i``'s single-env ``info`` into the stacked ``out`` (arrays made on first sight when ``n``)."""
    for key, value in info.items():
        if isinstance(value, dict):
            _put(out.setdefault(key, {}), value, i, n)
        else:
            if key not in out:
                if isinstance(value, np.ndarray):
                    out[key] = np.zeros((n, *value.shape), value.dtype)
                elif isinstance(value, int | float | bool | np.number):
                    out[key] = np.zeros(n, type(value))
                else:
                    out[key] = np.full(n, None, object)
            out[key][i] = value
        if f"_{key}" not in out:
            out[f"_{key}"] = np.zeros(n, bool)
        out[f"_{key}"][i] = True


def make_hover_vector(num_envs: int = 1, **kwargs: Any) -> ToA5GVectorEnv:
    """Vector entry point of ``ToA5GHover-v0``."""
    return ToA5GVectorEnv(num_envs, "hover", **kwargs)


def make_track_vector(num_envs: int = 1, **kwargs: Any) -> ToA5GVectorEnv:
    """Vector entry point of ``ToA5GTrack-v0``."""
    return ToA5GVectorEnv(num_envs, "track", **kwargs)

