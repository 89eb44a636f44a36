"""Replay: a trajectory drives the MuJoCo quadrotor kinematically; IMU + ToA feed an estimator.

``run_replay(ReplayConfig(...))`` is the Python form of ``toa5g replay``.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import json
import math
import operator
import os
import time
from dataclasses import InitVar, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from toa5g import __version__
from toa5g.estimators import (
    G_W,
    EskfConfig,
    Estimator,
    GroundTruth,
    InitialState,
    associate,
    ate,
    ate_se3,
    make_estimator,
    position_bound,
    quat_conj,
    quat_log,
    quat_mul,
    rmse_xyz,
    rpe,
    timing_stats,
)
from toa5g.radio import (
    RANGE_MODELS,
    BsLayout,
    ChannelFileError,
    ChannelModel,
    ClockModel,
    Deployment,
    MeasurementMaker,
    MultipathChannels,
    RangeMeasurement,
    RangeModel,
    SignalRadio,
    Snr,
    check_measurement,
    epoch_times,
    flag_los,
    get_deployment,
    get_scenario,
    load_quadriga,
    merge_links,
    scenario_groups,
    simulate_ranges,
    write_text_atomic,
)

from ._builtin import builtin_motion
from ._datasets import (
    DatasetError,
    find_ground_truth,
    load_euroc,
    load_trajectory_file,
    resolve_ground_truth_path,
    save_tum,
)
from ._export import export_run, load_initial_state, load_toa, recorded_true_ranges, toa_folder
from ._imu import (
    ImuData,
    ImuNoiseModel,
    ImuProfile,
    VibrationModel,
    clock_fields,
    clock_options,
    noise_at_rest,
    sensor_options,
)
from ._physics import QuadrotorPhysics
from ._plausibility import check_sequence, raise_on_errors
from ._recording import RunLog, write_recording
from ._scene import SceneLineOfSight, scene_model
from ._trajectory import Kinematics, Motion, SplineMotion, Trajectory

IMU_MODES = ("sim", "real")
MAX_DURATION_S = 86_400.0
"""The longest run a config accepts [s]: a day (its IMU stream alone is 17 M samples; 1e12 s would need PiB)."""
RADIOS = (*RANGE_MODELS, "signal")
"""The radios a closed loop can simulate; a replay also takes ``file`` (the ranges recorded with the sequence)."""


@dataclass(frozen=True, kw_only=True)
class ReplayConfig:
    """One replay run (the fields are the ``toa5g replay`` flags).

    Args:
        sequence: ``builtin:NAME``, a EuRoC ASL folder, or one trajectory file (TUM ``.txt`` or ASL ``.csv``;
            with ``imu="sim"``).
        ground_truth: ground-truth file overriding the folder's (ASL csv or TUM txt).
        imu: ``sim`` (MuJoCo replay + IMU model) or ``real`` (the dataset's IMU, the paper's setting).
        vibration: add rotor vibration to the simulated IMU.
        deployment: the site (``toa5g.radio.Deployment``, a built-in name such as ``paper:3`` or ``factory``, or a
            deployment file): room, base stations, obstacles, scenario and the radio chain (range model or
            signal chain, detector, SNR, ToA rate).
        scenario, bs, radio, detector, snr_db, rate_hz: shorthands applied to the deployment (None keeps its own;
            they are not stored: ``config.deployment`` holds the result, see ``Deployment.with_radio``): the
            scenario of every BS, its first ``bs`` BS, the radio model (``gaussian``, ``quantized``, ``signal``),
            the signal chain's detector and per-RE SNR [dB] (``"link_budget"``: from the path loss), the ToA rate.
        channel: ``signal`` radio channels: ``model`` (our generator, drawn from ``seed``) or a stored-channel .npz
            for this sequence (the paper's BS positions).
        measurement: what the ranges measure (``toa5g.radio.MEASUREMENT_KINDS``): ``toa`` (the paper's, the UE clock
            known), ``pseudorange`` (the UE clock's offset in every range), ``tdoa`` (differences to a reference BS)
            or ``rtt`` (two-way ranges); the clocks are the deployment's (``Deployment.clock``).
        recorded_ranges: replay the ranges recorded in the sequence's ``mav0/toa0/`` (``toa5g export`` writes them;
            see ``toa5g.env.load_toa``) instead of simulating any; the deployment is then the one stored with them
            (``radio="file"`` is the shorthand).
        estimator: registered estimator name.
        seed: seed of the one Generator every random draw comes from.
        duration_s: crop the run to its first ``duration_s`` seconds (None: all).
        rpe_delta: RPE pair distance [frames of the evaluated stream, 200 Hz].
    """

    sequence: str = "builtin:lissajous"
    ground_truth: str | None = None
    imu: str = "sim"
    vibration: bool = True
    deployment: Deployment | str = "paper"
    channel: str = "model"
    estimator: str = "eskf"
    seed: int = 0
    duration_s: float | None = None
    rpe_delta: int = 1
    recorded_ranges: bool = False
    measurement: str = "toa"
    scenario: InitVar[str | None] = None
    bs: InitVar[int | None] = None
    radio: InitVar[str | None] = None
    detector: InitVar[str | None] = None
    snr_db: InitVar[float | str | None] = None
    rate_hz: InitVar[float | None] = None

    def __post_init__(self, scenario, bs, radio, detector, snr_db, rate_hz) -> None:
        if self.imu not in IMU_MODES:
            raise ValueError(f"imu must be one of {IMU_MODES}, got {self.imu!r}")
        if radio == "file" or self.recorded_ranges:
            object.__setattr__(self, "recorded_ranges", True)
            given = {k: v for k, v in (("scenario", scenario), ("bs", bs), ("detector", detector),
                                       ("snr_db", snr_db), ("rate_hz", rate_hz)) if v is not None}
            if given:
                raise ValueError(f"radio='file' replays the ranges recorded with {self.sequence}, made with the "
                                 f"deployment stored beside them; drop {', '.join(given)}")
            deployment = recorded_deployment(self.sequence)
        else:
            deployment = get_deployment(self.deployment).with_radio(scenario=scenario, bs=bs, model=radio,
                                                                    detector=detector, snr_db=snr_db,
                                                                    rate_hz=rate_hz)
        object.__setattr__(self, "deployment", deployment)
        check_measurement(self.measurement)
        if self.recorded_ranges and self.measurement != "toa":
            raise ValueError(f"measurement={self.measurement!r} makes simulated ranges; recorded ranges (radio='file') "
                             "carry their own kind in mav0/toa0/data.csv: drop the measurement")
        radio = deployment.radio
        if radio.model == "signal" and len(set(deployment.scenarios)) > 1 and self.channel != "model":
            raise ValueError(f"deployment {deployment.name}: stored channels hold one scenario, but its BS use "
                             f"{', '.join(sorted(set(deployment.scenarios)))}; use channel 'model'")
        if self.channel != "model" and not Path(self.channel).is_file():
            raise ChannelFileError(f"channel {self.channel!r}: no such file; pass 'model' or a stored-channel "
                                   ".npz (e.g. <SEQUENCE>/mmMAGIC_Indoor_LOS.npz)")
        if self.duration_s is not None and not 0 < self.duration_s <= MAX_DURATION_S:
            raise ValueError(f"duration_s must be in (0, {MAX_DURATION_S:g}] s (a day) or None, "
                             f"got {self.duration_s!r}")
        if self.imu == "real" and (self.sequence.startswith("builtin:") or Path(self.sequence).is_file()):
            raise ValueError(f"imu='real' needs a EuRoC sequence folder ({self.sequence!r} has no real IMU); "
                             "use imu='sim' or pass a EuRoC folder")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields, the deployment as its file layout."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        out["deployment"] = self.deployment.to_dict()
        return out

    def label(self) -> dict[str, Any]:
        """The fields with the deployment as ``name#hash``: names a run in recordings."""
        return {**self.to_dict(), "deployment": f"{self.deployment.name}#{self.deployment.content_hash}"}


def _shorthand_properties(cls: type, names: tuple[str, ...]) -> None:
    """Read-only properties for a config's shorthand InitVars, derived from its deployment (``config.bs`` is the
    number of BS it runs with, not the None the InitVar defaults to)."""
    getters = {"scenario": lambda d: d.scenario, "bs": lambda d: len(d.bs), "radio": lambda d: d.radio.model,
               "detector": lambda d: d.radio.detector, "snr_db": lambda d: d.radio.snr_db,
               "rate_hz": lambda d: d.radio.rate_hz}
    for name in names:
        setattr(cls, name, property(lambda self, get=getters[name]: get(self.deployment),
                                    doc=f"The deployment's {name} (a shorthand when constructing)."))


_shorthand_properties(ReplayConfig, ("scenario", "bs", "detector", "snr_db", "rate_hz"))
ReplayConfig.radio = property(lambda self: "file" if self.recorded_ranges else self.deployment.radio.model,
                              doc="The radio model, or ``file`` for recorded ranges (a shorthand when constructing).")


def recorded_deployment(sequence: str) -> Deployment:
    """The deployment stored with a sequence's recorded ranges (``mav0/toa0/sensor.yaml``)."""
    path = toa_folder(sequence) / "sensor.yaml"
    if sequence.startswith("builtin:") or not path.is_file():
        raise DatasetError(f"radio='file' needs ranges recorded with the sequence: {path} not found (toa5g export "
                           "writes mav0/toa0/ with data.csv and the deployment as sensor.yaml)")
    return Deployment.load(path)


@dataclass
class ReplayResult:
    """Summary metrics (``summary``, JSON-ready) and the estimated trajectory."""

    summary: dict[str, Any]
    t: np.ndarray
    p_WB: np.ndarray
    q_WB: np.ndarray
    reference: Trajectory
    measurements: list[RangeMeasurement] = field(repr=False)
    smoothed: tuple[np.ndarray, np.ndarray, np.ndarray] | None = field(default=None, repr=False)
    """(t, p_WB, q_WB) of the estimator's smoothed trajectory, when it has one."""
    cov: list | None = field(default=None, repr=False)
    """(N,) the estimate's (15, 15) error covariance at each pose, or None where the estimator gives none."""
    true_range_m: np.ndarray | None = field(default=None, repr=False)
    """(M,) the noise-free value behind each of ``measurements`` (the true distance, for ``toa``)."""

    @property
    def position_sigma_m(self) -> np.ndarray | None:
        """(N,) √trace of the position covariance at each pose (NaN where there is none; None without ``cov``).
        Computed when asked (the figure), not for every replay."""
        if self.cov is None:
            return None
        return np.array([math.nan if c is None else math.sqrt(max(c[12, 12] + c[13, 13] + c[14, 14], 0.0))
                         for c in self.cov])

    def plot(self, path: str | os.PathLike) -> Path:
        """Draw the run (``toa5g replay --plot``): path, height, error with the 3σ band, range errors per BS."""
        from toa5g._figures import range_errors, write_run_figure

        ref = self.reference
        inside = (self.t >= ref.t[0]) & (self.t <= ref.t[-1])
        t = self.t[inside]
        truth = np.column_stack([np.interp(t, ref.t, ref.p_WB[:, i]) for i in range(3)])
        s = self.summary
        ranges = range_errors(self.measurements, self.true_range_m)
        title = f"{s['sequence']}, {s['scenario']}, {s['bs']} BS, {s['radio']}, imu={s['imu']}"
        sigma = self.position_sigma_m
        return write_run_figure(path, title, t, self.p_WB[inside], truth, None if sigma is None else sigma[inside],
                                smoothed=None if self.smoothed is None else self.smoothed[:2], ranges=ranges,
                                estimator=s["estimator"])


def _crop(traj: Trajectory, duration_s: float | None) -> Trajectory:
    if duration_s is None:
        return traj
    keep = traj.t <= traj.t[0] + duration_s
    v = None if traj.v_WB is None else traj.v_WB[keep]
    return Trajectory(traj.t[keep], traj.p_WB[keep], traj.q_WB[keep], v, traj.name, traj.t0_ns)


def load_motion(config: ReplayConfig) -> tuple[Motion, Trajectory, ImuData | None, str]:
    """(motion, reference trajectory, real IMU or None, sequence name) for a config.

    A EuRoC sequence (or trajectory file) is read and its spline fitted once per process (the fit takes about a
    second): later calls with the same files and duration get the same objects, with read-only arrays, as long as
    the files read are unchanged (their sizes and modification times are part of the key).
    """
    if config.sequence.startswith("builtin:"):
        motion = builtin_motion(config.sequence.removeprefix("builtin:"), config.duration_s)
        return motion, motion.sample(200.0), None, motion.name
    sequence = os.path.abspath(os.path.expanduser(config.sequence))
    ground_truth = None if config.ground_truth is None else os.path.abspath(
        resolve_ground_truth_path(config.ground_truth, sequence if Path(sequence).is_dir() else None))
    return _euroc_motion(sequence, ground_truth, config.duration_s, _euroc_files_stamp(sequence, ground_truth))


@functools.lru_cache(maxsize=8)
def _euroc_motion(sequence: str, ground_truth: str | None, duration_s: float | None,
                  _stamp: tuple) -> tuple[Motion, Trajectory, ImuData | None, str]:
    if Path(sequence).is_file():  # a flight as one trajectory file: no IMU
        traj = load_trajectory_file(sequence)
        reference, imu, name = _crop(traj, duration_s), None, traj.name
    else:
        seq = load_euroc(sequence, ground_truth)
        reference, imu, name = _crop(seq.ground_truth, duration_s), seq.imu, seq.name
    motion = SplineMotion(reference)
    raise_on_errors(check_sequence(reference, imu, motion, sequence))  # wrong units or columns: stop here
    if imu is not None:
        imu = imu.select((imu.t >= reference.t[0]) & (imu.t <= reference.t[-1]))
    for array in (reference.t, reference.p_WB, reference.q_WB, reference.v_WB,
                  *(() if imu is None else (imu.t, imu.w_WB_B, imu.aproper_WB_B))):
        if array is not None:
            array.flags.writeable = False  # shared by every later call: nobody may change them
    return motion, reference, imu, name


def _euroc_files_stamp(sequence: str, ground_truth: str | None) -> tuple:
    """(path, size, mtime) of the files a EuRoC load can read (IMU, ground truth, sensor.yaml): the cache key's
    part that changes when the data does. Missing folders give an empty stamp (the load then says what is wrong)."""
    mav0 = Path(sequence) if Path(sequence).name == "mav0" else Path(sequence) / "mav0"
    files = [Path(p) for p in (ground_truth, sequence) if p is not None and Path(p).is_file()]
    for sub in ("imu0", "state_groundtruth_estimate0"):
        if (mav0 / sub).is_dir():
            files += sorted(p for p in (mav0 / sub).iterdir() if p.is_file())
    stamp = []
    for path in files:
        try:
            st = path.stat()
        except OSError:
            continue
        stamp.append((str(path), st.st_size, st.st_mtime_ns))
    return tuple(stamp)


@functools.lru_cache(maxsize=4)
def line_of_sight(deployment: Deployment) -> SceneLineOfSight | None:
    """The ray caster of a deployment's MuJoCo scene (None for a site without obstacles: every link is clear)."""
    if not deployment.obstacles:
        return None
    return SceneLineOfSight(scene_model(deployment), deployment)


# -- the replay's stages: load → synthesize sensors → simulate ranges → run the estimator → score → write ------
def synthesize_imu(config: ReplayConfig, motion: Motion, real_imu: ImuData | None,
                   rng: np.random.Generator) -> tuple[ImuData, Kinematics]:
    """(the IMU stream, the true state at every IMU tick): the dataset's IMU or MuJoCo's ideal one plus noise."""
    if config.imu == "real" and real_imu is None:
        raise FileNotFoundError(f"{config.sequence}: no mav0/imu0/data.csv[.gz]; imu='real' needs it")
    t_imu = real_imu.t if real_imu is not None else np.arange(motion.t_start, motion.t_end + 1e-9, 1.0 / 200.0)
    truth = motion.evaluate(t_imu)  # the true state at every IMU tick: ideal IMU, prior, GroundTruth messages
    if config.imu == "real":
        return real_imu, truth
    ideal = QuadrotorPhysics().ideal_imu(truth)
    noise = ImuNoiseModel(vibration=VibrationModel() if config.vibration else None)
    return noise.apply(ideal, rng)[0], truth


@dataclass
class EstimatorRun:
    """What an estimator gave over a message stream: its pose at every truth tick, covariances, per-call timings."""

    t: np.ndarray
    p_WB: np.ndarray
    q_WB: np.ndarray
    cov: list
    predict_s: list[float]
    update_s: list[float]
    gated: list[bool]


def run_estimator(estimator: Estimator, imu: ImuData, truth: Kinematics,
                  ranges: list[RangeMeasurement], progress: bool = False) -> EstimatorRun:
    """Feed the time-ordered IMU samples, ground truth (for estimators that ask) and ranges to ``estimator``
    (``progress``: a bar over the flight's seconds, in a terminal)."""
    from toa5g import progress_bar

    stream: list[tuple[float, int, Any]] = [(s.t, 0, s) for s in imu.samples()]
    stream += [(float(t), 1, GroundTruth(float(t), p, q, v))
               for t, p, q, v in zip(truth.t, truth.p_WB, truth.q_WB, truth.v_WB, strict=True)]
    stream += [(z.t, 2, z) for z in ranges]
    stream.sort(key=operator.itemgetter(0, 1))  # by time, then IMU, truth, ranges

    predict_s, update_s, gated = [], [], []
    est_t, est_p, est_q, est_cov = [], [], [], []
    clock = time.perf_counter
    t0 = stream[0][0] if stream else 0.0
    bar = progress_bar(round(stream[-1][0] - t0) if stream else 0, "replay", "s", progress,
                       bar_format="{desc}: {n:.0f}/{total:.0f} s of flight |{bar}| {elapsed}<{remaining}")
    shown = 0
    for i, (_, kind, message) in enumerate(stream):
        if i % 4000 == 0 and (done := round(message.t - t0)) > shown:
            bar.update(done - shown)
            shown = done
        if kind == 2:
            rejected = getattr(estimator, "n_rejected", 0)
        start = clock()
        estimator.process(message)
        elapsed = clock() - start
        if kind == 0:
            predict_s.append(elapsed)
        elif kind == 2:
            update_s.append(elapsed)
            gated.append(getattr(estimator, "n_rejected", 0) > rejected)
        else:  # after the IMU sample and truth at this tick: record the estimate
            s = estimator.estimate()
            est_t.append(message.t)
            est_p.append(s.p_WB)
            est_q.append(s.q_WB)
            est_cov.append(s.cov)
    bar.close()
    if refused := getattr(estimator, "refused", None):  # rows refused at a deferred update (pseudoranges, TDoA)
        gated = [g or (z.t, z.bs_id) in refused for g, z in zip(gated, ranges, strict=True)]
    return EstimatorRun(np.array(est_t), np.array(est_p), np.array(est_q), est_cov, predict_s, update_s, gated)


def run_replay(config: ReplayConfig = ReplayConfig(), estimator: Estimator | None = None,
               estimator_options: dict[str, Any] | None = None,
               record_path: str | os.PathLike | None = None, progress: bool = False,
               export: str | os.PathLike | None = None, bag: str | None = None) -> ReplayResult:
    """Run one replay and score it against the reference trajectory.

    Args:
        config: what to run.
        estimator: an estimator object to use instead of ``config.estimator`` (built from the
            same initial state by the caller).
        estimator_options: keyword options for the registered estimator's factory.
        record_path: also write the run as a Rerun recording (``.rrd``) there, after it is scored (also when
            the estimator diverged: the recording then ends at the last finite estimate).
        progress: a progress bar with ETA on stderr while the estimator runs (only in a terminal).
        export: also write the run's streams and truth to this folder (``export_run``: a EuRoC ASL folder with
            a ``mav0/toa0/`` range stream, TUM files of the truth and the estimates, a tidy ranges.csv).
        bag: with ``export``, also a ROS 2 bag of the run in ``export/bag`` (``mcap`` or ``sqlite3``).
    """
    if bag is not None and export is None:
        raise ValueError("bag= is written into the export folder: pass export= too")
    wall0 = time.perf_counter()
    rng = np.random.default_rng(config.seed)
    imu_rng, radio_rng, clock_rng = rng.spawn(3)  # (the third child leaves the first two's draws as they were)
    motion, reference, real_imu, name = load_motion(config)
    imu, truth = synthesize_imu(config, motion, real_imu, imu_rng)
    initial = InitialState(t=float(imu.t[0]), p_WB=truth.p_WB[0], q_WB=truth.q_WB[0], v_WB=truth.v_WB[0])
    recorded = (load_initial_state(config.sequence, reference.t0_ns)
                if config.imu == "real" and Path(config.sequence).expanduser().is_dir() else None)
    if recorded is not None:  # an exported run: start where its estimator started
        if recorded.t > imu.t[0] + 1e-9:
            raise DatasetError(f"{config.sequence}: its initial_state.json is at t = {recorded.t:.9f} s, after the "
                               f"first IMU sample ({imu.t[0]:.9f} s); it must be at or before the IMU stream's start")
        initial = recorded
    # the ranges from the estimator's start (an exported flight's first epoch is at its t = 0, before the first IMU
    # sample) to the IMU stream's end
    maker = MeasurementMaker(config.measurement, config.deployment.clock, [b.id for b in config.deployment.bs],
                             config.deployment.p_WA, initial.p_WB, clock_rng)
    ranges, range_sigma, los_s = simulate_replay_ranges(config, motion, initial.t, imu.t[-1], reference.t0_ns,
                                                        radio_rng, maker)
    ranges = measurements_of(maker, ranges, motion, clocked=config.deployment.radio.model != "signal")
    deployment = config.deployment
    layout = deployment.layout

    estimator_name = config.estimator if estimator is None else type(estimator).__name__
    at_rest = noise_at_rest(imu, imu.profile) if config.imu == "real" and imu.profile is not None else None
    if estimator is None:
        options = clock_options(config.estimator, estimator_options, config.deployment.clock)
        estimator = make_estimator(config.estimator, initial, **sensor_options(config.estimator, options, imu, at_rest))
    run = run_estimator(estimator, imu, truth, ranges, progress)
    est_t, est_p, est_q, est_cov, gated = run.t, run.p_WB, run.q_WB, run.cov, run.gated
    bad = ~np.all(np.isfinite(est_p), axis=1) | ~np.all(np.isfinite(est_q), axis=1)
    if np.any(bad):
        if record_path is not None:
            n = int(np.argmax(bad))
            log = _run_log(name, estimator_name, deployment, truth, est_t[:n], est_p[:n], est_q[:n], est_cov[:n],
                           ranges, gated, true_ranges_m(ranges, motion, maker), imu, config)
            log.events.append((float(est_t[n]), "ERROR", f"estimator {estimator_name!r} diverged (non-finite pose)"))
            write_recording(record_path, log)
        raise FloatingPointError(f"estimator {estimator_name!r} produced a non-finite pose at t={est_t[bad][0]:.3f} s "
                                 f"({int(bad.sum())} of {len(bad)} estimates); it diverged or is broken")

    i_est, i_ref = associate(est_t, reference.t, max_diff=0.01)
    p_e, q_e = est_p[i_est], est_q[i_est]
    p_r, q_r = reference.p_WB[i_ref], reference.q_WB[i_ref]
    rel = rpe(p_e, q_e, p_r, q_r, delta=config.rpe_delta)
    ate_smoothed, smoothed, scored_smoothed = None, None, None
    if callable(getattr(estimator, "smoothed_trajectory", None)):
        s_t, s_p, s_q = smoothed = estimator.smoothed_trajectory()
        i_s, i_r = associate(s_t, reference.t, max_diff=0.01)
        ate_smoothed = ate(s_p[i_s], reference.p_WB[i_r])
        rel_s = rpe(s_p[i_s], s_q[i_s], reference.p_WB[i_r], reference.q_WB[i_r], delta=config.rpe_delta)
        scored_smoothed = {"ate_m": ate_smoothed, "rmse_xyz_m": rmse_xyz(s_p[i_s], reference.p_WB[i_r]).tolist(),
                           "rpe_t_m": rel_s.translation_rmse_m, "rpe_r_deg": rel_s.rotation_rmse_deg}
    bound = None
    if ranges and config.estimator not in ("truth", "imu"):
        ideal_f = np.einsum("nji,nj->ni", truth.R_WB, truth.a_WB - G_W)  # R_WBᵀ(a − g)
        imu_model = getattr(estimator, "config", None)
        imu_model = getattr(imu_model, "imu", imu_model)  # a graph keeps its IMU model in config.imu
        t_b, p_b, sigma_b, p_ref, sigma_ref = bound_rows(ranges)
        clock_truth = config.deployment.clock  # the bound knows the true clock models: the limit, not a filter's
        truth_fields = clock_fields(clock_truth)
        truth_fields["clock_drift0_sigma_ppb"] = max(truth_fields["clock_drift0_sigma_ppb"], 1e-6)  # (must be > 0)
        bound_config = dataclasses.replace(imu_model if isinstance(imu_model, EskfConfig) else EskfConfig(),
                                           **truth_fields)
        bound = position_bound(truth.t, truth.p_WB, truth.q_WB, truth.w_WB_B, ideal_f, t_b, p_b, sigma_b,
                               bound_config, p_ref, sigma_ref,
                               ClockModel(oscillator=clock_truth.oscillator) if config.measurement == "pseudorange"
                               else None)

    radio = deployment.radio
    recorded_true = recorded_true_ranges(config.sequence, reference.t0_ns, ranges) if config.recorded_ranges else None
    true_m = true_ranges_m(ranges, motion, maker) if recorded_true is None else recorded_true
    clock = clock_series(estimator, maker)  # the UE clock against the truth (pseudoranges), for scores and plots
    summary: dict[str, Any] = {
        "sequence": name,
        "imu": config.imu,
        "deployment": deployment_summary(deployment),
        "scenario": deployment.scenario,
        "bs": len(deployment.bs),
        "radio": config.radio,
        "detector": radio.detector if config.radio == "signal" else None,
        "channel": config.channel if radio.model == "signal" else None,
        "estimator": estimator_name,
        "initial_state": "ground truth" if recorded is None else "recorded",  # what the estimator started from
        "seed": config.seed,
        "duration_s": float(reference.t[i_ref[-1]] - reference.t[i_ref[0]]),
        "wall_s": time.perf_counter() - wall0,
        "los_s": los_s,
        "ate_m": ate(p_e, p_r),
        "ate_se3_m": ate_se3(p_e, p_r),
        "rmse_xyz_m": rmse_xyz(p_e, p_r).tolist(),
        "rpe_t_m": rel.translation_rmse_m,
        "rpe_r_deg": rel.rotation_rmse_deg,
        "rpe_delta": {"value": rel.delta, "unit": rel.delta_unit, "pairs": rel.n_pairs},
        "measurement": config.measurement,
        **clock_scores(maker, clock),
        "ate_smoothed_m": ate_smoothed,
        "smoothed": scored_smoothed,  # ATE, E_x/E_y/E_z, RPE of the smoothed track (None without one)
        "bound_filter_m": None if bound is None else bound.filter_rms_m(),
        "bound_smooth_m": None if bound is None else bound.smooth_rms_m(),
        **consistency(est_t, est_cov, est_p, est_q, truth),
        "nis_mean": float(np.mean(estimator.nis)) if getattr(estimator, "nis", None) else None,
        "gated_ranges": getattr(estimator, "n_rejected", None),
        **rejection_summary(ranges, gated if hasattr(estimator, "n_rejected") else None),
        "zero_velocity_updates": getattr(estimator, "n_zupt", None),
        "imu_noise": imu_noise_summary(imu, at_rest),
        "n_poses": len(i_est),
        "n_ranges": len(ranges),
        "range_sigma_m": range_sigma,
        **link_summary(ranges, true_m, len(layout)),
        "timing": {"predict": timing_stats(np.array(run.predict_s)), "update": timing_stats(np.array(run.update_s)),
                   "solve": timing_stats(np.array(getattr(estimator, "update_s", [])))},
        "ground_truth": ground_truth_used(config),
        "config": config.to_dict(),
        "version": __version__,
    }
    if record_path is not None:
        log = _run_log(name, estimator_name, deployment, truth, est_t, est_p, est_q, est_cov, ranges, gated, true_m,
                       imu, config)
        log.smoothed = None if smoothed is None else smoothed[:2]
        log.clock = None if clock is None else (clock[0], clock[1], clock[3])
        log.summary = {k: v for k, v in summary.items() if k != "config"}
        log.events.append((float(est_t[-1]), "INFO", f"replay finished: ATE {summary['ate_m']:.3f} m"
                           + ("" if ate_smoothed is None else f", smoothed {ate_smoothed:.3f} m")
                           + f", {sum(gated)} ranges gated"))
        write_recording(record_path, log)
    if export is not None:
        ref_v = reference.v_WB if reference.v_WB is not None else motion.evaluate(reference.t).v_WB
        label = config.estimator if estimator_name == config.estimator else "estimate"
        trajectories = {label: (est_t, est_p, est_q)}
        if smoothed is not None:
            trajectories[f"{label}_smoothed"] = smoothed
        summary["export"] = [str(p) for p in export_run(
            export, imu=imu, truth_t=reference.t, truth_p=reference.p_WB, truth_q=reference.q_WB, truth_v=ref_v,
            ranges=ranges, true_range_m=true_m, deployment=deployment, t0_ns=reference.t0_ns,
            estimates=trajectories, bag=bag, initial=initial)]
    return ReplayResult(summary, est_t, est_p, est_q, reference, ranges, smoothed, est_cov, true_m)


def ground_truth_used(config: ReplayConfig) -> dict[str, str] | None:
    """The ``ground_truth`` entry of a result: the file scored against and where it was found (``GROUND_TRUTH_PLACES``
    of a sequence folder, ``given`` by ``--ground-truth``, or the ``trajectory file`` itself); None for a built-in."""
    if config.sequence.startswith("builtin:"):
        return None
    sequence = os.path.abspath(os.path.expanduser(config.sequence))
    if Path(sequence).is_file():
        return {"file": sequence, "source": "trajectory file"}
    if config.ground_truth is not None:
        return {"file": os.path.abspath(resolve_ground_truth_path(config.ground_truth, sequence)), "source": "given"}
    path, source = find_ground_truth(sequence)
    return {"file": str(path), "source": source}


def imu_noise_summary(imu: ImuData, at_rest: ImuProfile | None) -> dict[str, Any] | None:
    """The ``imu_noise`` entry of a result: the stream's declared white-noise densities and those measured at rest."""
    if imu.profile is None:
        return None

    def white(profile: ImuProfile | None) -> dict[str, float] | None:
        return None if profile is None else {"accel": profile.accelerometer_noise_density,
                                             "gyro": profile.gyroscope_noise_density}
    return {"declared": white(imu.profile), "at_rest": white(at_rest), "vibration_free": imu.vibration_free}


def deployment_summary(deployment: Deployment) -> dict[str, Any]:
    """The ``deployment`` entry of a result: name, content hash, BS ids, obstacle count."""
    return {"name": deployment.name, "hash": deployment.content_hash, "bs_ids": [b.id for b in deployment.bs],
            "obstacles": len(deployment.obstacles), "scenario": deployment.scenario}


def _run_log(name: str, estimator_name: str, deployment: Deployment, truth: Kinematics, t: np.ndarray,
             p: np.ndarray, q: np.ndarray, cov: list, ranges: list[RangeMeasurement], gated: list[bool],
             true_m: np.ndarray, imu: ImuData, config: ReplayConfig) -> RunLog:
    """The replay's arrays for its recording (estimates on the truth's ticks; ranges with their noise-free
    values ``true_m``)."""
    n = len(t)
    cov_p = np.full((n, 3, 3), np.nan)
    for i, c in enumerate(cov[:n]):
        if c is not None:
            cov_p[i] = c[12:15, 12:15]
    label = config.label()
    return RunLog(name=name, estimator=estimator_name, bs_p=deployment.p_WA, t=t, truth_p=truth.p_WB[:n],
                  truth_q=truth.q_WB[:n], est_p=p, est_q=q, est_cov_p=cov_p, range_t=np.array([z.t for z in ranges]),
                  range_bs=np.array([z.bs_id for z in ranges], int), range_m=np.array([z.range for z in ranges]),
                  range_sigma=np.array([z.sigma for z in ranges]), range_true_m=true_m,
                  range_gated=np.array(gated, bool), range_los=np.array([z.los is not False for z in ranges], bool),
                  imu_t=imu.t, gyro=imu.w_WB_B, accel=imu.aproper_WB_B, config=config.to_dict(),
                  deployment=deployment,
                  recording_id="/".join(f"{k}={v}" for k, v in label.items() if k != "estimator"))


def simulate_replay_ranges(config: ReplayConfig, motion: Motion, t_start: float, t_end: float, t0_ns: int,
                           rng: np.random.Generator, maker: MeasurementMaker | None = None
                           ) -> tuple[list[RangeMeasurement], float, float]:
    """The run's ranges (time, then BS order), the sigma estimators are told, and the line-of-sight test's wall
    time [s] (ray casting in the deployment's MuJoCo scene; 0 for a site without obstacles).

    With a ``maker`` of an unsynchronized kind, the statistical radios put its clock terms into the ranges before
    their sample grid (``MeasurementMaker.offsets_m``); the signal chain's ranges get them from the maker later."""
    if config.recorded_ranges:  # the ranges recorded with the sequence (its mav0/toa0/), in the run's window
        recorded, _ = load_toa(config.sequence, t0_ns)
        ranges = [z for z in recorded if t_start <= z.t <= t_end]
        return ranges, float(np.median([z.sigma for z in ranges])) if ranges else 0.0, 0.0
    deployment = config.deployment
    layout, radio = deployment.layout, deployment.radio
    scenario = get_scenario(deployment.scenarios[0])  # the sigma handed on is BS 1's (per BS in each range)
    caster = line_of_sight(deployment)
    t_toa = epoch_times(t_start, t_end, radio.rate_hz)
    p_toa = motion.evaluate(t_toa).p_WB
    loss, los_s = None, 0.0
    if caster is not None and (radio.model != "signal" or config.channel == "model"):  # (stored: on its own track)
        start = time.perf_counter()
        loss = caster.loss_db(p_toa)
        los_s = time.perf_counter() - start
    if radio.model != "signal":
        model = RangeModel(kind=radio.model, rate_hz=radio.rate_hz)
        offset = (None if maker is None or maker.kind == "toa" or not len(t_toa)
                  else np.array([maker.offsets_m(t) for t in t_toa.tolist()]))
        ranges = simulate_ranges(t_toa, p_toa, layout, deployment.scenarios, model, rng, loss, deployment.nlos,
                                 offset)
        return ranges, model.sigma_m(scenario), los_s
    snr = Snr(mode="link_budget") if radio.snr_db is None else Snr(snr_db=radio.snr_db)
    signal = SignalRadio(scenario=scenario, detector=radio.detector, snr=snr)
    if config.channel == "model":  # the BS of each scenario among them (one, as a rule) through its own chain
        parts = []
        for name, rows in scenario_groups(deployment.scenarios):
            sub = BsLayout(p_WA=layout.p_WA[rows])
            group_loss = None if loss is None else loss[:, rows]
            channels = ChannelModel(scenario=name).generate(t_toa, p_toa, sub.p_WA, rng, group_loss)
            chain = SignalRadio(scenario=name, detector=radio.detector, snr=snr)
            parts.append((rows, flag_los(chain.simulate(channels, rng).measurements(sub), group_loss)))
        return merge_links(parts, layout.p_WA), signal.range_sigma_m, los_s
    channels = stored_channels_for(config.channel, scenario.channel_model, motion, t_start, t_end, len(layout),
                                   t0_ns)
    if not np.allclose(channels.p_bs_W, layout.p_WA, atol=0.05):
        raise ChannelFileError(f"{config.channel}: its base stations are not those of deployment "
                               f"{deployment.name}; stored channels hold the paper's BS (use --deployment "
                               "paper:K, or channel 'model' for another site)")
    if caster is not None:  # the file's direct paths, attenuated where the deployment's obstacles block them
        start = time.perf_counter()
        loss = caster.loss_db(channels.p_rx_W)
        los_s = time.perf_counter() - start
        channels = attenuate_direct_path(channels, loss)
    layout = BsLayout(p_WA=channels.p_bs_W, names=layout.names)
    return flag_los(signal.simulate(channels, rng).measurements(layout), loss), signal.range_sigma_m, los_s


def attenuate_direct_path(channels: MultipathChannels, loss_db: np.ndarray) -> MultipathChannels:
    """Stored channels with each link's path 0 (the direct path) attenuated by the obstacles' loss (N, K) [dB]."""
    gains = channels.gains.copy()
    gains[:, :, 0] *= 10.0 ** (-np.asarray(loss_db, float).T / 20.0)
    return dataclasses.replace(channels, gains=gains)


def stored_channels_for(path: str | os.PathLike, channel_model: str, motion: Motion, t_start: float, t_end: float,
                        n_bs: int, t0_ns: int, max_offset_m: float = 0.05) -> MultipathChannels:
    """The stored channels of ``path`` within [t_start, t_end] for the first ``n_bs`` BS, checked against the run.

    The file's epochs are put on the run's clock through ``t0_ns`` (the trajectory's t = 0 in dataset ns).

    Raises:
        ChannelFileError: another scenario, too few BS, no epochs in the run, or a receiver track more than
            ``max_offset_m`` from the trajectory (a file for another sequence).
    """
    channels = load_quadriga(path, t0_ns)
    if channels.channel_model and channels.channel_model != channel_model:
        raise ChannelFileError(f"{path}: channels of {channels.channel_model!r}, but the run's scenario uses "
                               f"{channel_model!r}; pick the matching --scenario or file")
    if channels.n_links < n_bs:
        raise ChannelFileError(f"{path}: {channels.n_links} BS stored, {n_bs} requested")
    keep = (channels.t >= t_start) & (channels.t <= t_end)  # the estimator starts at t_start: nothing before
    if not np.any(keep):
        raise ChannelFileError(f"{path}: no epoch within the run's {t_start:.3f}..{t_end:.3f} s "
                               f"(file: {channels.t[0]:.3f}..{channels.t[-1]:.3f} s); is it for another sequence?")
    channels = channels.select(slice(0, n_bs), np.flatnonzero(keep))
    offset = np.linalg.norm(channels.p_rx_W - motion.evaluate(channels.t).p_WB, axis=1)
    if offset.max() > max_offset_m:
        i = int(np.argmax(offset))
        raise ChannelFileError(f"{path}: its receiver is {offset[i]:.3f} m from the trajectory at "
                               f"t = {channels.t[i]:.3f} s (allowed {max_offset_m} m); is it for another sequence?")
    return channels


def consistency(t: np.ndarray, cov: list[np.ndarray | None], p_WB: np.ndarray, q_WB: np.ndarray,
                truth: Kinematics) -> dict[str, Any]:
    """NEES of the estimates against the truth, with the ground truth's constant attitude offset taken out.

    The error is [δθ, δp] with q_true = q̂ ⊗ Exp(δθ) and p_true = p̂ + δp, against the [δθ, δp] block of the
    estimator's covariance, at the estimates recorded on the truth's IMU ticks (estimates without a covariance,
    e.g. a graph before its first solve, are skipped). A ground truth whose body frame sits a constant rotation
    off the IMU's (a hand-eye calibration error: EuRoC's V1_01 TUM file is 2.7° off the accelerometer's gravity,
    its vicon2gt file 0.8°) adds that rotation to every δθ; it is estimated as the mean of the error rotations
    (``attitude_offset_deg``), removed before ``nees_mean`` (6 dof: ≈ 6 if consistent) and
    ``nees_attitude_mean`` (3 dof), and kept in ``nees_raw_mean``. ``nees_position_mean`` (3 dof) needs no
    attitude at all. All None without covariances.
    """
    none = dict.fromkeys(("nees_mean", "nees_raw_mean", "nees_position_mean", "nees_attitude_mean",
                          "attitude_offset_deg"))
    have = np.array([c is not None for c in cov])
    if len(t) != len(truth.t) or not np.any(have):
        return none
    c = np.array([x for x in cov if x is not None])
    idx = np.r_[0:3, 12:15]
    block = c[:, idx][:, :, idx]
    q_err = quat_mul(quat_conj(q_WB[have]), truth.q_WB[have])
    q_err *= np.where(q_err[:, :1] < 0, -1.0, 1.0)  # one hemisphere (small errors: w > 0)
    q_off = q_err.mean(axis=0)
    q_off /= np.linalg.norm(q_off)
    dp = truth.p_WB[have] - p_WB[have]

    def nees(err: np.ndarray, cov_block: np.ndarray) -> float:
        return float(np.mean(np.einsum("ni,ni->n", err, np.linalg.solve(cov_block, err[:, :, None])[:, :, 0])))

    dtheta = quat_log(quat_mul(q_err, np.broadcast_to(quat_conj(q_off), q_err.shape)))
    return {"nees_mean": nees(np.concatenate([dtheta, dp], axis=1), block),
            "nees_raw_mean": nees(np.concatenate([quat_log(q_err), dp], axis=1), block),
            "nees_position_mean": nees(dp, block[:, 3:, 3:]),
            "nees_attitude_mean": nees(dtheta, block[:, :3, :3]),
            "attitude_offset_deg": float(np.degrees(np.linalg.norm(quat_log(q_off[None])[0])))}


def true_ranges_m(ranges: list[RangeMeasurement], motion: Motion, maker: MeasurementMaker | None = None) -> np.ndarray:
    """(N,) each row's noise-free value [m]: the true distance from its BS to the trajectory at its time, less the
    reference's for a ``tdoa`` row, plus the clock terms ``maker`` drew (``MeasurementMaker.clock_term_m``)."""
    if not ranges:
        return np.zeros(0)
    t = np.array([z.t for z in ranges])
    p = motion.evaluate(t).p_WB
    out = np.linalg.norm(p - np.array([z.p_WA for z in ranges]), axis=1)
    if maker is not None and maker.kind != "toa":
        for i, z in enumerate(ranges):
            if z.kind == "tdoa":
                out[i] -= np.linalg.norm(p[i] - np.asarray(z.p_WA_ref, float))
            out[i] += maker.clock_term_m(z)
    return out


def measurements_of(maker: MeasurementMaker, ranges: list[RangeMeasurement], motion: Motion, *,
                    clocked: bool = False) -> list[RangeMeasurement]:
    """The run's ToA ranges (time, then BS order) as ``maker.kind`` measurements, epoch by epoch (``clocked``: the
    radio put the maker's clock terms in already)."""
    if maker.kind == "toa" or not ranges:
        return ranges
    cut = [0] + [i for i in range(1, len(ranges)) if ranges[i].t != ranges[i - 1].t] + [len(ranges)]
    t = np.array([ranges[i].t for i in cut[:-1]])
    true = (np.linalg.norm(motion.evaluate(t).p_WB[:, None, :] - maker.p_WA[None], axis=2)
            if maker.kind == "rtt" else None)
    out: list[RangeMeasurement] = []
    for k, (a, b) in enumerate(itertools.pairwise(cut)):
        out += maker(ranges[a:b], None if true is None else true[k], clocked=clocked)
    return out


def clock_series(estimator: Any, maker: MeasurementMaker) -> tuple[np.ndarray, ...] | None:
    """(t, the estimator's UE clock offset [s], its drift [s/s] or None, the true offset, the true drift) at the
    estimator's clock epochs of a pseudorange run; None for the other kinds or an estimator without a clock."""
    if maker.kind != "pseudorange" or not callable(getattr(estimator, "clock_estimates", None)) or not maker.log:
        return None
    t, offset, drift = estimator.clock_estimates()
    log = np.array(maker.log)
    return t, offset, drift, np.interp(t, log[:, 0], log[:, 1]), np.interp(t, log[:, 0], log[:, 2])


def clock_scores(maker: MeasurementMaker, series: tuple[np.ndarray, ...] | None) -> dict[str, Any]:
    """``clock``: the clocks drawn (``MeasurementMaker.summary``; None for ``toa``), and where the estimator
    reports its UE clock (``series``, from ``clock_series``): ``clock_offset_rmse_ns`` (after its first 5 s: the
    first fix and the drift take a few epochs), and ``clock_drift_rmse_ppb`` where it estimates the drift."""
    out: dict[str, Any] = {"clock": maker.summary() if maker.kind != "toa" else None, "clock_offset_rmse_ns": None,
                           "clock_drift_rmse_ppb": None}
    if series is None or not len(series[0]):
        return out
    t, offset, drift, true_offset, true_drift = series
    keep = t >= t[0] + 5.0 if t[-1] - t[0] > 10.0 else np.ones(len(t), bool)
    out["clock_offset_rmse_ns"] = float(np.sqrt(np.mean((offset[keep] - true_offset[keep]) ** 2)) * 1e9)
    if drift is not None:
        out["clock_drift_rmse_ppb"] = float(np.sqrt(np.mean((np.asarray(drift)[keep] - true_drift[keep]) ** 2)) * 1e9)
    return out


def bound_rows(ranges: list[RangeMeasurement]) -> tuple[np.ndarray, ...]:
    """``position_bound``'s range rows: (t, p_WA, sigma, p_ref, sigma_ref): ``tdoa`` rows with their reference,
    the other kinds as they are (p_ref None; a pseudorange's clock joins the bound's state)."""
    rows = [z for z in ranges if z.kind == "tdoa"]
    if not rows:  # toa, rtt, and pseudoranges (their clock is in the bound's state)
        return (np.array([z.t for z in ranges]), np.array([z.p_WA for z in ranges]),
                np.array([z.sigma for z in ranges]), None, None)
    refs = [(z.p_WA_ref, z.sigma_ref) for z in rows]
    return (np.array([z.t for z in rows]), np.array([z.p_WA for z in rows]), np.array([z.sigma for z in rows]),
            np.array([r[0] for r in refs], float), np.array([r[1] for r in refs], float))


def range_error_stats(ranges: list[RangeMeasurement], true_m: np.ndarray) -> dict[str, Any]:
    """Range error (measured - true distance ``true_m``) per BS: mean, std, RMS [m] and the count beyond 3 sigma (a
    difference's σ holds its reference's too)."""
    if not ranges:
        return {}
    bs = np.array([z.bs_id for z in ranges])
    err = np.array([z.range for z in ranges]) - true_m
    sigma = np.array([math.hypot(z.sigma, z.sigma_ref) if z.kind == "tdoa" else z.sigma for z in ranges])
    ids = np.unique(bs)
    return {
        "rms_m": float(np.sqrt(np.mean(err ** 2))),
        "mean_m": [float(err[bs == k].mean()) for k in ids],
        "std_m": [float(err[bs == k].std()) for k in ids],
        "beyond_3_sigma": int(np.sum(np.abs(err) > 3 * sigma)),
        "n": len(ranges),
    }


def link_summary(ranges: list[RangeMeasurement], true_m: np.ndarray, n_bs: int) -> dict[str, Any]:
    """``nlos_fraction`` (of all ranges), ``nlos_fraction_per_bs`` and ``range_error`` (all of them, plus ``los``
    and ``nlos`` splits) of a run's ranges; a range without a LOS flag counts as line of sight."""
    nlos = np.array([z.los is False for z in ranges], bool)
    bs = np.array([z.bs_id for z in ranges], int)
    per_bs = [float(nlos[bs == k].mean()) if np.any(bs == k) else 0.0 for k in range(n_bs)]
    error = range_error_stats(ranges, true_m)
    if ranges:
        for key, keep in (("los", ~nlos), ("nlos", nlos)):
            error[key] = range_error_stats([z for z, k in zip(ranges, keep, strict=True) if k], true_m[keep]) or None
    return {"nlos_fraction": float(nlos.mean()) if ranges else 0.0, "nlos_fraction_per_bs": per_bs,
            "range_error": error}


def rejection_summary(ranges: list[RangeMeasurement], gated: list[bool] | None) -> dict[str, Any]:
    """``rejected_nlos_fraction`` (of the NLOS ranges, those the estimator refused: the higher the better) and
    ``rejected_los_fraction`` (of the LOS ranges: good ones thrown away), None where a class is empty or the
    estimator does not say what it refused (``gated`` None)."""
    if not ranges or gated is None:
        return {"rejected_nlos_fraction": None, "rejected_los_fraction": None}
    nlos = np.array([z.los is False for z in ranges], bool)
    refused = np.array(gated, bool)
    return {"rejected_nlos_fraction": float(refused[nlos].mean()) if nlos.any() else None,
            "rejected_los_fraction": float(refused[~nlos].mean()) if (~nlos).any() else None}


def write_json(path: str | os.PathLike, data: dict[str, Any]) -> None:
    """Write a result as JSON (NaN/inf as null: strict JSON)."""
    write_text_atomic(path, json.dumps(json_safe(data), indent=2) + "\n")


def json_safe(value: Any) -> Any:
    """NaN/inf → None and numpy scalars → Python, so that a result is strict JSON."""
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_outputs(result: ReplayResult, json_path: str | os.PathLike | None = None,
                  traj_path: str | os.PathLike | None = None) -> None:
    """Write the JSON summary and/or the estimated trajectory (TUM, dataset clock)."""
    if json_path is not None:
        write_json(json_path, result.summary)
    if traj_path is not None:
        save_tum(Path(traj_path), result.t, result.p_WB, result.q_WB, result.reference.t0_ns)
