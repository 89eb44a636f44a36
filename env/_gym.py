"""``ToA5GHover-v0``: hover with the estimator in the loop (Gymnasium).

The policy sees only what the estimator believes; the truth is in ``info`` for scoring.

Action (``Box(-1, 1, (4,), float32)``), by ``action``:
    ``setpoint`` (default): position offset from the target (×``setpoint_range_m``) and yaw (×π), flown by
    the geometric controller; ``ctbr``: collective thrust (0 … 2·m·g) and body rates (×``max_rate_radps``),
    tracked by a rate loop; ``motors``: the four rotor thrusts (0 … thrust_max).
Observation (``Box(float32)``), from the ESTIMATE (``observation="estimate"``) or, for privileged
baselines, the truth (``observation="truth"``): position error to the target (3), velocity (3), the first
two columns of R_WB (6, a continuous attitude), bias-corrected body rates (3), the last action (4), clipped
to ±20 m, ±20 m/s, ±1, ±35 rad/s, ±1.
Reward = ``alive`` (1) − ``position`` (|e_p|) − 0.1·``velocity`` (|v − v_ref|, v_ref = 0 when hovering)
− 0.01·``action`` (|a|²), all from the TRUTH; the terms are in ``info["reward_terms"]`` and sum exactly to the reward.
Termination: crash (contact with the floor or an obstacle, or z < 5 cm above the floor), tilt > 60°, leaving
the deployment's flight volume, estimator divergence (non-finite estimate, or an estimate more than 3 m outside
the volume); truncation after ``episode_s``.
Info, the same keys, types and shapes at every step and reset (so Gymnasium's vector envs can stack it): ``t`` (k·dt of
an integer physics tick: exact multiples, no drift), ``truth`` (p, q, v, ω), ``estimate`` (p, q, v, biases,
``position_cov``), ``estimator_health`` (``rejected_ranges`` so far, -1 for an estimator that does not count them;
``nis_last``), ``position_sigma_m``, ``position_error_m``, this step's ``ranges`` as (E, K) arrays, one row per range
epoch the step can hold (E = ⌈range rate / control rate⌉, 1 by default) and one column per BS (``t`` (E,), ``range_m``
(the row's value: a difference to the reference BS for ``measurement="tdoa"``, whose column is then empty), ``valid``,
``los``: the geometry's line-of-sight flag, truth for scoring; 0 / False where no range came), ``reward_terms`` (zeros
at reset) and ``reason`` ("" while the episode runs). Never None and never NaN (NaN is unequal to itself, which
Gymnasium's determinism check reads as a difference): a value the estimator does not provide is 0 (``position_cov``,
``position_sigma_m`` of ``truth``; ``nis_last`` before the first innovation), and ``position_error_m`` of a non-finite
estimate is inf. The step's wall time is ``env.unwrapped.last_step_s`` (kept out of ``info`` so that same-seed infos are
identical).

``gym.make`` wraps the env in a ``TimeLimit`` of ``max_episode_steps`` = ⌈``episode_s`` · ``control_hz``⌉ (from the
kwargs given), so ``env.spec.max_episode_steps`` is set; the env also truncates itself at that step.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections.abc import Callable
from pathlib import Path
from types import MappingProxyType
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from toa5g.estimators import Estimator, GroundTruth, ImuSample, InitialState, make_estimator
from toa5g.estimators._kernels import observation
from toa5g.radio import (
    BaseStation,
    BsLayout,
    ChannelModel,
    Deployment,
    GroupedSignalSampler,
    MeasurementMaker,
    RangeModel,
    RangeSampler,
    SignalRadio,
    SignalSampler,
    Snr,
    check_measurement,
    get_deployment,
    scenario_groups,
    unknown_name,
)
from toa5g.radio._schema import check_option, positive

from ._control import EstimateFollower, GeometricController, GeometricGains, _cross
from ._dynamics import DynamicsConfig, QuadrotorDynamics
from ._export import EpisodeStreams
from ._imu import ADIS16448, ImuData, ImuNoiseModel, ImuProfile, VibrationModel, clock_options, sensor_options
from ._recording import EpisodeRecorder
from ._replay import MAX_DURATION_S, RADIOS
from ._scene import SceneLineOfSight, visible_obstacles

ACTIONS = ("setpoint", "ctbr", "motors")
ENV_OPTIONS = MappingProxyType({
    "control_hz": positive("Hz", 1000.0), "episode_s": positive("s", MAX_DURATION_S),
    "setpoint_range_m": positive("m", 100.0), "max_rate_radps": positive("rad/s", 100.0)})
"""The env's numeric keywords (checked at ``gym.make``; the radio ones by the deployment, the rest by their types)."""
OBSERVATIONS = ("estimate", "truth")
_ZERO3 = np.zeros(3)
_ZERO3.flags.writeable = False
MAX_TILT_DEG = 60.0
_COS_MAX_TILT = math.cos(math.radians(MAX_TILT_DEG))
IMU_RATE_HZ = 200.0
REWARD_TERMS = ("alive", "position", "velocity", "action")
"""The keys of ``info["reward_terms"]`` (their sum is the reward)."""


def max_episode_steps(episode_s: float, control_hz: float) -> int:
    """Control steps in an episode of ``episode_s`` at ``control_hz``: ⌈episode_s · control_hz⌉ (a 1e-9 slack for
    products like 30 · 100 that floats round up)."""
    return max(1, math.ceil(episode_s * control_hz - 1e-9))


def _episode_path(base: Path, episode: int) -> Path:
    """Where episode ``episode`` of a per-episode output goes: ``base`` for the first, ``<stem>-ep<n><suffix>``
    beside it after (a recording ``run.rrd`` → ``run-ep1.rrd``, an export folder ``run`` → ``run-ep1``)."""
    return base if episode == 0 else base.with_name(f"{base.stem}-ep{episode}{base.suffix}")


def make_env(env_class: str, **kwargs: Any) -> gym.Env:
    """The Gymnasium entry point: the env ``env_class`` (``hover`` or ``track``) in a ``TimeLimit`` at its own
    episode length, so that ``env.spec.max_episode_steps`` follows ``episode_s`` and ``control_hz``."""
    cls = {"hover": ToA5GHoverEnv, "track": ToA5GTrackEnv}[env_class]
    check_keywords(cls, kwargs)
    env = cls(**kwargs)
    return gym.wrappers.TimeLimit(env, env.max_episode_steps)


def check_keywords(cls: type, kwargs: dict[str, Any], extra: tuple[str, ...] = ()) -> None:
    """A TypeError that names the valid keywords (and the closest) for a keyword ``cls`` does not take."""
    import inspect

    named = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    valid = {name for c in cls.__mro__ if "__init__" in vars(c)
             for name, p in inspect.signature(vars(c)["__init__"]).parameters.items()
             if name != "self" and p.kind in named}
    valid |= set(extra)
    for key in kwargs:
        if key not in valid:
            error = unknown_name(f"keyword of {cls.__name__}", key, valid)
            raise TypeError(str(error)) from None


def make_hover(**kwargs: Any) -> gym.Env:
    """Entry point of ``ToA5GHover-v0`` (see ``make_env``)."""
    return make_env("hover", **kwargs)


def make_track(**kwargs: Any) -> gym.Env:
    """Entry point of ``ToA5GTrack-v0`` (see ``make_env``)."""
    return make_env("track", **kwargs)


class ToA5GHoverEnv(gym.Env):
    """Hover at ``target`` from a seeded random start with IMU + 5G ToA + an estimator in the loop.

    Args:
        estimator: registered name, or a callable ``initial -> Estimator`` (your own class).
        estimator_options: keyword options for a registered estimator's factory (e.g. ``{"quantization_aware": True}``).
        deployment: the site: a ``toa5g.radio.Deployment``, a built-in name (``paper``, ``paper:3``, ``factory``)
            or a deployment file. Its room is the flight volume, its obstacles are in the MuJoCo scene (the
            vehicle can hit them; they block links by ray casting), its radio chain is the default below.
        scenario, bs, radio, range_rate_hz, detector, snr_db: shorthands over the deployment (None: its own):
            the scenario of every BS; the first ``bs`` of its BS (or a (K, 3) array of positions in its room);
            ``gaussian``/``quantized`` range model or ``signal`` (each BS's PRS through a spatially consistent
            multipath channel drawn at reset, noise and a ToA detector, epoch by epoch along the true flight);
            ToA epochs per second; the ToA detector (``paper``, ``refined``, ``tapered``, ``robust``) and the per-RE
            SNR [dB] (``"link_budget"``: from the path loss) of ``signal``.
        channel_model: ``signal`` only: the channel model (default: the scenario's ``ChannelModel``; pass one with
            ``blockage=`` for random LOS blockage episodes on top of the geometry's).
        action, observation: see the module docstring.
        control_hz: env step rate (must divide the 200 Hz IMU rate; physics runs at 1 kHz in 5 ms MuJoCo
            blocks, one IMU sample each, stamped at the block's last physics step). episode_s: time limit [s].
        target: hover point [m]. start_offset_m: half-width of the uniform start offset [m], one number or
            (x, y, z).
        imu: the IMU noise profile (``ImuProfile``), or the path of an ASL ``sensor.yaml``; None: ADIS16448.
        vibration: rotor vibration in the IMU: True (the EuRoC-like default), False, or a ``VibrationModel``.
        dynamics: motor lag, drag, wind (``DynamicsConfig``).
        setpoint_range_m, max_rate_radps: action scales. render_mode: None or ``rgb_array``.
        record_path: write every episode as a Rerun recording (``.rrd``; see ``toa5g.env.write_recording``):
            the first to this path, episode n ≥ 1 to ``<stem>-ep<n>.rrd`` beside it. Written when the
            episode ends (or at the next reset / close); off by default, and it never changes the episode.
        export_dir: write every episode's IMU samples, ranges, truth (at every IMU tick, from the spawn state at
            t = 0) and estimate (at every step) as an export folder (``toa5g.env.export_run``: EuRoC ASL with a
            ``mav0/toa0/`` range stream, TUM tracks, ranges.csv) there, episode n ≥ 1 beside it as for
            ``record_path``; written
            when the episode ends (or at the next reset / close); it never changes the episode.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(self, estimator: str | Callable[[InitialState], Estimator] = "eskf",
                 deployment: Deployment | str = "paper", scenario: str | None = None,
                 bs: int | np.ndarray | None = None, radio: str | None = None, range_rate_hz: float | None = None,
                 detector: str | None = None, snr_db: float | str | None = None,
                 channel_model: ChannelModel | None = None,
                 action: str = "setpoint", observation: str = "estimate", control_hz: float = 100.0,
                 episode_s: float = 30.0, target: tuple[float, float, float] = (0.0, 0.0, 1.0),
                 start_offset_m: float | tuple[float, float, float] = 0.3, imu: ImuProfile | str | None = None,
                 vibration: bool | VibrationModel = True, dynamics: DynamicsConfig | None = None,
                 gains: GeometricGains | None = None, setpoint_range_m: float = 1.0, max_rate_radps: float = 3.0,
                 render_mode: str | None = None, record_path: str | os.PathLike | None = None,
                 estimator_options: dict[str, Any] | None = None,
                 export_dir: str | os.PathLike | None = None, measurement: str = "toa") -> None:
        if action not in ACTIONS:
            raise ValueError(f"action must be one of {ACTIONS}, got {action!r}")
        if observation not in OBSERVATIONS:
            raise ValueError(f"observation must be one of {OBSERVATIONS}, got {observation!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        control_hz, episode_s, setpoint_range_m, max_rate_radps = (
            check_option(type(self).__name__, name, value, ENV_OPTIONS[name]) for name, value in (
                ("control_hz", control_hz), ("episode_s", episode_s), ("setpoint_range_m", setpoint_range_m),
                ("max_rate_radps", max_rate_radps)))
        if radio is not None and radio not in RADIOS:
            raise unknown_name("radio", radio, RADIOS)
        self.measurement = check_measurement(measurement)
        site = get_deployment(deployment)
        if bs is not None and not np.isscalar(bs):  # BS positions given as an array: in the deployment's room
            p = np.asarray(bs, float)
            if p.ndim != 2 or p.shape[1] != 3:
                raise ValueError(f"bs must be a number of BS or a (K, 3) array of positions [m], got shape {p.shape}")
            stations = tuple(BaseStation(id=f"BS{k + 1}", position=tuple(x)) for k, x in enumerate(p.tolist()))
            site = dataclasses.replace(site, name=f"{site.name.split(':')[0]}+custom", bs=stations)
            bs = None
        self.deployment = site.with_radio(scenario=scenario, bs=bs, model=radio, rate_hz=range_rate_hz,
                                          detector=detector, snr_db=snr_db)
        setup = self.deployment.radio
        self._dyn = QuadrotorDynamics(dynamics, self.deployment)
        steps = 1.0 / (control_hz * self._dyn.dt)
        if steps < 1 or abs(steps - round(steps)) > 1e-9:
            raise ValueError(f"control_hz={control_hz} must divide the physics rate {1 / self._dyn.dt:g} Hz")
        if round(steps) % round(1.0 / (IMU_RATE_HZ * self._dyn.dt)):
            raise ValueError(f"control_hz={control_hz} must divide the {IMU_RATE_HZ:g} Hz IMU rate (e.g. 100, 50)")
        self._steps_per_control = round(steps)
        self._steps_per_imu = round(1.0 / (IMU_RATE_HZ * self._dyn.dt))
        self._steps_per_range = max(1, round(1.0 / (setup.rate_hz * self._dyn.dt)))
        self._tick_hz = 1.0 / self._dyn.dt  # t = step / tick_hz: an integer clock (1 kHz: every t exact to 1 ulp)
        self._tick_ns = round(self._dyn.dt * 1e9)  # the IMU's stamps are whole ns: t = ns·1e-9, as a dataset reads
        self._epochs_per_step = -(-self._steps_per_control // self._steps_per_range)  # rows of info["ranges"]
        self.layout = self.deployment.layout
        self.radio = setup.model
        scenario = self.deployment.scenario
        if setup.model == "signal":  # PRS waveform through a spatially consistent multipath channel, then a detector
            self._groups = scenario_groups(self.deployment.scenarios)  # one chain per scenario among the BS
            if channel_model is not None and len(self._groups) > 1:
                raise ValueError(f"deployment {self.deployment.name}: its BS use several scenarios; channel_model "
                                 "sets one channel for all of them")
            snr = Snr(snr_db=setup.snr_db) if setup.snr_db is not None else Snr(mode="link_budget")
            self._signal_radios = {name: SignalRadio(scenario=name, detector=setup.detector, snr=snr)
                                   for name, _ in self._groups}
            self._channel_models = {name: channel_model or ChannelModel(scenario=name) for name, _ in self._groups}
            self._range_model = RangeModel(rate_hz=setup.rate_hz)  # checks the rate
        elif channel_model is not None or detector not in (None, "paper"):
            raise ValueError(f"detector and channel_model apply to radio='signal', not radio={setup.model!r}")
        else:
            self._range_model = RangeModel(kind=setup.model, rate_hz=setup.rate_hz)
        self._scenario = scenario
        self._line_of_sight = SceneLineOfSight(self._dyn.model, self.deployment) if self.deployment.obstacles else None
        self._dyn.show_base_stations(self.deployment.p_WA)  # markers in renders
        room = self.deployment.room
        self._room = (*room.min, *room.max)
        self.estimator_name = estimator if isinstance(estimator, str) else getattr(estimator, "__name__", "custom")
        self.action_type, self.observation_type = action, observation
        self.control_hz, self.episode_s = float(control_hz), float(episode_s)
        self.max_episode_steps = max_episode_steps(self.episode_s, self.control_hz)
        self.target = np.array(target, dtype=float)
        self.target.flags.writeable = False  # reference() hands it out at every step
        site = self.deployment
        if self.target.shape != (3,) or not site.room.contains(self.target)[0]:
            raise ValueError(f"target {target!r} must be 3 numbers inside the flight volume of deployment {site.name} "
                             f"({list(site.room.min)} .. {list(site.room.max)} m)")
        for ob in site.obstacles:
            if ob.contains(self.target)[0]:
                raise ValueError(f"target {target!r} is inside obstacle {ob.name or ob.kind} of deployment "
                                 f"{site.name}; pick a point in free space")
        self.start_offset_m = np.broadcast_to(np.asarray(start_offset_m, float), (3,)).copy()
        if not np.all(self.start_offset_m >= 0):
            raise ValueError(f"start_offset_m must be >= 0 m (one number or x, y, z), got {start_offset_m!r}")
        if isinstance(imu, str | os.PathLike):
            from ._datasets import load_sensor_yaml

            imu = load_sensor_yaml(Path(imu))
        if not isinstance(imu, ImuProfile | None):
            raise TypeError(f"imu must be an ImuProfile, a sensor.yaml path or None, got {imu!r}")
        vib = VibrationModel() if vibration is True else (vibration or None)
        if not isinstance(vib, VibrationModel | None):
            raise TypeError(f"vibration must be True, False or a VibrationModel, got {vibration!r}")
        self._imu_model = ImuNoiseModel(profile=imu or ADIS16448, vibration=vib)
        if isinstance(estimator, str):  # with what the simulated IMU declares (its floor and start-bias spreads; no
            # ZUPT without vibration)
            options = sensor_options(estimator, clock_options(estimator, estimator_options, self.deployment.clock),
                                     self._imu_model.declared())
            make_estimator(estimator, InitialState(t=0.0, p_WB=np.zeros(3), q_WB=[1, 0, 0, 0]), **options)  # check
            self._factory = lambda initial: make_estimator(estimator, initial, **options)
        elif estimator_options:
            raise TypeError("estimator_options apply to a registered estimator name; a callable builds its own")
        elif callable(estimator):
            self._factory = estimator
        else:
            raise TypeError(f"estimator must be a registered name or a callable(initial) -> Estimator, "
                            f"got {estimator!r}")
        if not isinstance(gains, GeometricGains | None):
            raise TypeError(f"gains must be a GeometricGains or None, got {gains!r}")
        self.setpoint_range_m, self.max_rate_radps = float(setpoint_range_m), float(max_rate_radps)
        self._controller = GeometricController(self._dyn.mass, self._dyn.inertia, gains)
        self._follow = EstimateFollower(self._controller.gains.max_jump_rate_mps)
        self.render_mode = render_mode
        self._renderer = None
        self.action_space = spaces.Box(-1.0, 1.0, (4,), dtype=np.float32)
        high = np.array([20.0] * 3 + [20.0] * 3 + [1.0] * 6 + [35.0] * 3 + [1.0] * 4, dtype=np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)  # [m, m/s, -, rad/s, -]
        self._obs_low, self._obs_high = self.observation_space.low, self.observation_space.high
        self._estimator: Estimator | None = None
        self._ended = ""
        self.last_step_s = 0.0
        self.last_ranges: list = []  # the last step's RangeMeasurements (with their LOS flags)
        self.last_true_ranges_m: list[float] = []  # and the true distances at their epochs [m]
        if record_path is not None and Path(record_path).suffix != ".rrd":
            raise ValueError(f"record_path {str(record_path)!r}: expected a file name ending in .rrd")
        self.record_path = None if record_path is None else Path(record_path)
        self._recorder: EpisodeRecorder | None = None
        self._episode = -1
        self.recordings: list[Path] = []  # the files written so far
        self.export_dir = None if export_dir is None else Path(export_dir).expanduser()
        self._streams: EpisodeStreams | None = None
        self.exports: list[Path] = []  # the export folders written so far

    # -- Gymnasium API ------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        start_rng, imu_rng, radio_rng, self._dyn_rng, clock_rng = self.np_random.spawn(5)  # (4 first as before)
        p_ref, v_ref, _ = self.reference(0.0)
        p0 = p_ref + start_rng.uniform(-self.start_offset_m, self.start_offset_m, 3)
        site = self.deployment
        self._maker = MeasurementMaker(self.measurement, site.clock, [b.id for b in site.bs], site.p_WA, p0, clock_rng)
        q0 = np.array([1.0, 0.0, 0.0, 0.0])
        self._dyn.reset_state(p0, q0, v_ref)
        n_imu = int(self.episode_s * IMU_RATE_HZ) + 2
        zeros = np.zeros((n_imu, 3))
        noise, self._bias = self._imu_model.apply(ImuData(np.arange(n_imu) / IMU_RATE_HZ, zeros, zeros), imu_rng)
        self._noise = np.hstack([noise.w_WB_B, noise.aproper_WB_B])  # (n, 6): gyro, accelerometer
        if self.radio == "signal":
            epochs = np.arange(self.episode_s * self._range_model.rate_hz + 1) / self._range_model.rate_hz
            nlos = self._line_of_sight is not None
            if len(self._groups) == 1:  # one scenario (as a rule): one sampler over the whole layout
                name = self._groups[0][0]
                self._ranges = SignalSampler(self.layout, self._signal_radios[name], self._channel_models[name], p0,
                                             radio_rng, epochs, nlos=nlos)
            else:
                self._ranges = GroupedSignalSampler(self.layout, [
                    (rows, SignalSampler(BsLayout(p_WA=self.layout.p_WA[rows]), self._signal_radios[name],
                                         self._channel_models[name], p0, radio_rng, epochs, nlos=nlos))
                    for name, rows in self._groups])
        else:
            self._ranges = RangeSampler(self.layout, self.deployment.scenarios, self._range_model, radio_rng,
                                        self.deployment.nlos if self._line_of_sight is not None else None)
        initial = InitialState(t=0.0, p_WB=p0, q_WB=q0, v_WB=v_ref)
        self._estimator = self._factory(initial)
        self._feed_truth = bool(getattr(self._estimator, "uses_ground_truth", False))
        self._follow.reset()
        self._gyro = np.zeros(3)
        self._last_action = np.zeros(4, dtype=np.float32)
        self._k_imu = self._step = 0
        self._ended = ""  # why the episode ended ("" while it runs): step() refuses to go on after it
        self._n_noise = len(self._noise)
        self._finish_recording("reset before the episode ended")
        self._finish_export()
        self._episode += 1
        if self.export_dir is not None:
            self._streams = EpisodeStreams(_episode_path(self.export_dir, self._episode))
            self._streams.truth.append((0.0, p0.copy(), q0.copy(), np.array(v_ref, float)))
            self._streams.initial = initial
        if self.record_path is not None:
            path = _episode_path(self.record_path, self._episode)
            config = {"env": type(self).__name__, "seed": seed, "episode": self._episode, **self._record_config()}
            self._recorder = EpisodeRecorder(path, f"{type(self).__name__} episode {self._episode}",
                                             self.estimator_name, self.layout.p_WA, config, self.deployment)
        obs, s = self._observe()
        self._estimate = s  # nothing reaches the estimator until the next step: its estimate stays valid
        return obs, self._info(dict.fromkeys(REWARD_TERMS, 0.0), [], "", s)  # fresh dicts and arrays every call

    def step(self, action):
        if self._estimator is None:
            raise RuntimeError("call reset() before step()")
        if self._ended:
            raise RuntimeError(f"the episode has ended ({self._ended}); call reset() before step()")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (4,) or not (math.isfinite(sum(a.tolist())) or np.isfinite(a).all()):
            raise ValueError(f"action must be 4 finite numbers (clipped to [-1, 1]), got {action!r}")
        a = np.minimum(np.maximum(a, -1.0), 1.0)
        start = time.perf_counter()
        s = self._estimate  # the estimate the last observation was built from
        thrusts = self._thrusts(a, s)
        if not math.isfinite(sum(thrusts.tolist())):  # a diverged estimate: motors off, the episode ends below
            thrusts = np.zeros(4)
        measured, true_m = [], []
        dyn, process, recorder, noise = self._dyn, self._estimator.process, self._recorder, self._noise
        for _ in range(self._steps_per_control // self._steps_per_imu):  # IMU blocks, stepped inside MuJoCo
            if self._step % self._steps_per_range == 0:  # a ToA epoch at the block start
                zs, truths = self._range_epoch(dyn.state()[0])
                true_m += truths
                for z, true_z in zip(zs, truths, strict=True):
                    rejected = getattr(self._estimator, "n_rejected", 0)
                    process(z)
                    if recorder is not None:
                        recorder.ranges.append((z.t, z.bs_id, z.range, z.sigma, true_z,
                                                getattr(self._estimator, "n_rejected", 0) > rejected,
                                                z.los is not False))
                measured += zs
                if self._streams is not None:
                    self._streams.ranges += zs
                    self._streams.true_m += truths
            _, ideal = dyn.advance(thrusts, self._steps_per_imu, self._dyn_rng)  # thrusts are in range
            self._step += self._steps_per_imu
            # the sensors read at the start of the block's last step; stamped in whole ns and converted as the
            # dataset loaders convert, so an exported flight replays with the same sample times
            t_imu = (self._step - 1) * self._tick_ns * 1e-9
            if self._k_imu < self._n_noise:
                imu = ideal + noise[self._k_imu]  # [gyro, accelerometer] + this sample's noise
                w_m, a_m = imu[:3], imu[3:]
                self._gyro = w_m
                process(ImuSample(t_imu, w_m, a_m))
                self._k_imu += 1
                if self._streams is not None:
                    self._streams.imu.append((t_imu, w_m.tolist(), a_m.tolist()))
                    p_k, q_k, v_k, _ = dyn.state()
                    self._streams.truth.append((self._now, p_k, q_k, v_k))
                if recorder is not None:
                    recorder.imu.append((t_imu, w_m, a_m))
            if self._feed_truth:  # only to estimators that ask for it (the ``truth`` baseline)
                p_t, q_t, v_t, _ = dyn.state()
                bias = self._bias[max(self._k_imu - 1, 0)]  # the IMU's biases at its last sample
                process(GroundTruth(self._now, p_t, q_t, v_t, bias[:3], bias[3:]))
        truth = p_t, q_t, v_t, _ = dyn.state()
        self._last_action = a.astype(np.float32)
        obs, s = self._observe()
        self._estimate = s
        t = self._now
        p_ref, v_ref, _ = self.reference(t)
        (px, py, pz), (vx, vy, vz) = p_t.tolist(), v_t.tolist()
        (rx, ry, rz), (ux, uy, uz) = _floats(p_ref), _floats(v_ref)
        a0, a1, a2, a3 = a.tolist()
        # products, not ** 2 (CPython's pow differs from x * x in the last bit): the batched env's arithmetic
        dx, dy, dz, wx, wy, wz = px - rx, py - ry, pz - rz, vx - ux, vy - uy, vz - uz
        terms = {"alive": 1.0, "position": -math.sqrt(dx * dx + dy * dy + dz * dz),
                 "velocity": -0.1 * math.sqrt(wx * wx + wy * wy + wz * wz),
                 "action": -0.01 * (a0 * a0 + a1 * a1 + a2 * a2 + a3 * a3)}
        reward = float(sum(terms.values()))
        reason = self._termination(p_t, q_t, s)
        truncated = not reason and self._step >= self.max_episode_steps * self._steps_per_control
        self._ended = reason or ("time limit" if truncated else "")
        self.last_ranges, self.last_true_ranges_m = measured, true_m
        self.last_step_s = time.perf_counter() - start  # wall time, kept out of info so info stays deterministic
        if recorder is not None:
            recorder.steps.append((t, p_t, q_t, np.array(s.p_WB, float), np.array(s.q_WB, float),
                                   None if s.cov is None else s.cov[12:15, 12:15].copy(), terms, p_ref))
            if reason or truncated:
                self._finish_recording(reason or "time limit")
        if self._streams is not None:
            self._streams.estimate.append((t, np.array(s.p_WB, float), np.array(s.q_WB, float)))
            if reason or truncated:
                self._finish_export()
        return obs, reward, bool(reason), truncated, self._info(terms, measured, reason, s, truth)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        import mujoco

        if self._renderer is None:
            try:
                self._renderer = mujoco.Renderer(self._dyn.model, 240, 320)
            except Exception as exc:  # no usable OpenGL context: say how to get one
                gl = os.environ.get("MUJOCO_GL", "")
                raise RuntimeError(
                    f"render_mode='rgb_array' needs an OpenGL context and MuJoCo could not create one (MUJOCO_GL="
                    f"{gl!r}: {exc}). On a machine without a display set MUJOCO_GL=egl (GPU or Mesa's libEGL) or "
                    "MUJOCO_GL=osmesa (libOSMesa) before anything imports mujoco; toa5g picks one itself when it is "
                    "imported first and finds either library") from exc
            self._render_option = visible_obstacles()
        self._renderer.update_scene(self._dyn.data, scene_option=self._render_option)
        return self._renderer.render()

    def close(self) -> None:
        self._finish_recording("env closed before the episode ended")
        self._finish_export()
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def reference(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position, velocity, acceleration) the vehicle should have at time ``t``: the hover target (arrays
        shared between calls, read-only)."""
        return self.target, _ZERO3, _ZERO3

    # -- internals ----------------------------------------------------------------------------
    @property
    def _now(self) -> float:
        """The episode's time [s]: the integer physics tick over the tick rate (no float sum drifts)."""
        return self._step / self._tick_hz

    def _record_config(self) -> dict[str, Any]:
        site = self.deployment
        return {"estimator": self.estimator_name, "deployment": f"{site.name}#{site.content_hash}",
                "scenario": self._scenario, "bs": self.layout.p_WA.tolist(),
                "radio": self.radio, "measurement": self.measurement, "action": self.action_type,
                "observation": self.observation_type,
                "control_hz": self.control_hz, "episode_s": self.episode_s, "target": self.target.tolist(),
                "start_offset_m": self.start_offset_m.tolist(), "imu": self._imu_model.profile.name,
                "vibration": self._imu_model.vibration is not None}

    def _finish_export(self) -> None:
        streams, self._streams = self._streams, None
        if streams is not None and streams.imu:
            model = self._imu_model
            streams.write(self.deployment, self.estimator_name, model.declared_profile(), model.vibration is None)
            self.exports.append(streams.folder)

    def _finish_recording(self, reason: str) -> None:
        recorder, self._recorder = self._recorder, None
        if recorder is not None and (path := recorder.finish(reason)) is not None:
            self.recordings.append(path)

    def _range_epoch(self, p_now: np.ndarray) -> tuple[list, list[float]]:
        """The range rows of an epoch now, with the vehicle at ``p_now``: the radio's, through the measurement
        layer, and each row's noise-free value."""
        t_now = self._now
        loss = None if self._line_of_sight is None else self._line_of_sight.loss_db(p_now)
        if self.radio == "signal":
            zs = self._ranges.measure(t_now, p_now, loss)
        else:  # a statistical radio samples on the UE's clock: its terms go in before the grid
            zs = self._ranges.measure(t_now, p_now, loss, self._maker.offsets_m(t_now))
        distances = np.linalg.norm(p_now - self.layout.p_WA, axis=1).tolist()
        zs = self._maker(zs, distances, clocked=self.radio != "signal")  # toa: as the radio made them
        truths = [distances[z.bs_id] - (distances[z.ref_id] if z.kind == "tdoa" else 0.0)
                  + self._maker.clock_term_m(z) for z in zs]  # each row's noise-free value
        return zs, truths

    def _thrusts(self, a: np.ndarray, s) -> np.ndarray:
        dyn = self._dyn
        if self.action_type == "motors":
            return (a + 1.0) * 0.5 * dyn.thrust_max_n
        w_est = self._gyro - s.b_g
        if self.action_type == "ctbr":
            collective = (a[0] + 1.0) * dyn.mass * 9.81
            rate_ref = a[1:] * self.max_rate_radps
            J = dyn.inertia
            torque = J * self._controller.gains.kw * (rate_ref - w_est) + _cross(w_est, J * w_est)
            return dyn.thrusts_for(collective, torque)
        p_ref, v_ref, a_ref = self.reference(self._now)
        p_seen = self._follow(s.p_WB, s.v_WB, 1.0 / self.control_hz)  # estimate jumps rate-limited
        vectors = (p_seen, s.v_WB, s.q_WB, w_est, p_ref + a[:3] * self.setpoint_range_m, v_ref, a_ref)
        yaw = float(a[3]) * math.pi
        try:
            return self._controller.rotor_thrusts(dyn, *vectors, yaw)
        except TypeError:  # not float64 arrays (a user estimator's lists, say): convert and call again
            return self._controller.rotor_thrusts(dyn, *map(_float_array, vectors), yaw)

    def _observe(self):
        """(observation, estimate): the module docstring's layout, from the estimate or (``truth``) the physics;
        a non-finite entry (a diverged estimate) becomes 0, then the box clips it (compiled,
        ``estimators/_kernels.c``)."""
        s = self._estimator.estimate()
        if self.observation_type == "truth":
            p, q, v, w = self._dyn.state()
        else:
            p, q, v, w = s.p_WB, s.q_WB, s.v_WB, self._gyro - s.b_g
        p_ref, v_ref, _ = self.reference(self._now)
        obs, vectors, bounds = np.empty(19, np.float32), (p, v, q, w, p_ref, v_ref), (self._obs_low, self._obs_high)
        try:
            observation(obs, *vectors, self._last_action, *bounds)
        except TypeError:  # not float64 arrays (a user estimator's lists, say): convert and call again
            observation(obs, *map(_float_array, vectors), self._last_action, *bounds)
        return obs, s

    def _termination(self, p: np.ndarray, q: np.ndarray, s) -> str:
        # scalar float checks: numpy reductions on 3-vectors cost more than the checks themselves
        ex, ey, ez = _floats(s.p_WB)
        if not (math.isfinite(ex + ey + ez) and math.isfinite(sum(_floats(s.q_WB)))):
            return "estimator diverged (non-finite estimate)"
        x0, y0, z0, x1, y1, z1 = self._room
        if not (x0 - 3.0 < ex < x1 + 3.0 and y0 - 3.0 < ey < y1 + 3.0 and z0 - 3.0 < ez < z1 + 3.0):
            return "estimator diverged (estimate far outside the room)"
        x, y, z = p.tolist()
        if z < z0 + 0.05 or (self._dyn.data.ncon and self._dyn.in_contact()):
            return "crashed"
        w, qx, qy, qz = q.tolist()
        cos_tilt = 1.0 - 2.0 * (qx * qx + qy * qy) / (w * w + qx * qx + qy * qy + qz * qz)  # R[2, 2]
        if cos_tilt < _COS_MAX_TILT:
            tilt = math.degrees(math.acos(max(cos_tilt, -1.0)))
            return f"tilt {tilt:.0f} deg > {MAX_TILT_DEG:g}"
        if not (x0 <= x <= x1 and y0 <= y <= y1) or z > z1:
            return "left the room"
        return ""

    def _info(self, terms: dict[str, float], measured: list, reason: str, s, truth: tuple | None = None
              ) -> dict[str, Any]:
        """``s``: the estimate now; ``truth``: (p, q, v, w) now (read from the physics if not given; fresh
        arrays either way)."""
        p, q, v, w = self._dyn.state() if truth is None else truth
        cov = s.cov
        flat = np.concatenate([s.p_WB, s.q_WB, s.v_WB, s.b_g, s.b_a], dtype=float)  # one fresh copy, then views
        est = {"p_WB": flat[0:3], "q_WB": flat[3:7], "v_WB": flat[7:10], "b_g": flat[10:13], "b_a": flat[13:16],
               "position_cov": np.zeros((3, 3)) if cov is None else np.array(cov[12:15, 12:15], dtype=float)}
        nis = getattr(self._estimator, "nis", None)
        health = {"rejected_ranges": int(getattr(self._estimator, "n_rejected", -1)),
                  "nis_last": float(nis[-1]) if nis else 0.0}
        (px, py, pz), (ex, ey, ez) = p.tolist(), est["p_WB"].tolist()
        dx, dy, dz = ex - px, ey - py, ez - pz
        error = math.sqrt(dx * dx + dy * dy + dz * dz)
        return {"t": self._now, "truth": {"p_WB": p, "q_WB": q, "v_WB": v, "w_WB_B": w},
                "estimate": est, "estimator_health": health,
                "position_sigma_m": 0.0 if cov is None else math.sqrt(float(cov[12, 12] + cov[13, 13] + cov[14, 14])),
                "position_error_m": error if math.isfinite(error) else math.inf,
                "ranges": self._range_table(measured), "reward_terms": terms, "reason": reason}

    def _range_table(self, measured: list) -> dict[str, np.ndarray]:
        """``info["ranges"]``: this step's ranges as (E, K) arrays, epochs in time order, 0 / False where none."""
        e, k = self._epochs_per_step, len(self.layout)
        t, r = np.zeros(e), np.zeros((e, k))
        valid, los = np.zeros((e, k), bool), np.zeros((e, k), bool)
        row, last = -1, None
        for z in measured:
            if z.t != last:
                row, last = row + 1, z.t
                t[row] = z.t
            r[row, z.bs_id], valid[row, z.bs_id], los[row, z.bs_id] = z.range, True, z.los is not False
        return {"t": t, "range_m": r, "valid": valid, "los": los}


def _floats(v) -> list[float]:
    """Python floats of a short vector (arithmetic on NumPy scalars is several times slower)."""
    return v.tolist() if isinstance(v, np.ndarray) else [float(c) for c in v]


def _float_array(v) -> np.ndarray:
    """A float64 C-contiguous array of ``v`` (the compiled step code reads nothing else)."""
    return np.ascontiguousarray(v, dtype=float)


class ToA5GTrackEnv(ToA5GHoverEnv):
    """Follow a reference trajectory (``ToA5GTrack-v0``): the card's "follow EuRoC" mode.

    Everything is as in ``ToA5GHover-v0`` except that the target moves: ``reference`` is ``builtin:NAME``
    (hover, circle, figure8, lissajous) or a EuRoC ASL folder (its ground truth, or ``ground_truth``), and
    the controller gets its velocity and acceleration as feed-forward. Observation and reward use the error
    to the reference at the current time; the episode is the reference's length unless ``episode_s`` is shorter.

    Args:
        reference: ``builtin:NAME`` or a EuRoC folder. ground_truth: a ground-truth file for the folder.
        **kwargs: as ``ToA5GHoverEnv`` (``target`` is ignored).
    """

    def __init__(self, reference: str = "builtin:lissajous", ground_truth: str | None = None,
                 episode_s: float | None = None, **kwargs: Any) -> None:
        from ._replay import ReplayConfig, load_motion

        self.motion, *_ = load_motion(ReplayConfig(sequence=reference, ground_truth=ground_truth))
        length = self.motion.t_end - self.motion.t_start
        kwargs["target"] = tuple(self.motion.evaluate(np.array([self.motion.t_start])).p_WB[0])  # (not flown to)
        super().__init__(episode_s=length if episode_s is None else min(episode_s, length), **kwargs)
        self.reference_name = reference
        # the reference on the control grid, evaluated once (the controller and the reward read it per step)
        t = np.arange(round(self.episode_s * self.control_hz) + 1) / self.control_hz
        k = self.motion.evaluate(self.motion.t_start + np.minimum(t, length))
        self._ref = (k.p_WB, k.v_WB, k.a_WB)
        for array in self._ref:
            array.flags.writeable = False  # reference() hands out its rows

    def reference(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        i = min(round(t * self.control_hz), len(self._ref[0]) - 1)
        return self._ref[0][i], self._ref[1][i], self._ref[2][i]
