"""Offline Rerun recordings (``.rrd``) of replays and closed-loop episodes.

A run is first gathered into a ``RunLog`` (plain numpy arrays, filled while the run goes or built from
its result) and written at the end in whole columns with ``send_columns``: one call per entity, never
one per sample. The recording is headless (a file sink; no viewer is spawned) and reads the run's
results without feeding anything back, so a run computes the same numbers with or without it.

Entity paths (W is ``world``, z up, metres; one timeline ``time``, seconds since the start of the run;
``<est>`` is the estimator's name, so runs of several estimators overlay in one viewer):

* ``world/room`` (volume and floor), ``world/bs`` (labelled BS points), ``world/truth/path`` and
  ``world/<est>/path`` (line strips; ``world/<est>/smoothed`` offline; ``world/reference/path`` when
  tracking), ``world/truth/body`` and ``world/<est>/body`` (the pose over time, a box shape under it),
  ``world/<est>/covariance`` (the position 3-sigma ellipsoid at each range epoch), ``world/<est>/ranges``
  (BS → estimate lines per epoch, coloured by residual; gated ranges red, outliers beyond 3 sigma of the
  truth orange, both labelled);
* ``plots/error/<est>/{x,y,z,norm,running_ate,attitude_deg}``, ``plots/consistency/<est>/{nees_position,
  sigma_position_m}``, ``plots/residual/<est>/bs<k>``, ``plots/range/bs<k>``, ``plots/imu/{gyro,accel}/{x,y,z}``,
  ``plots/reward/<est>/<term>`` (env episodes), ``plots/clock/{<est>,truth}/offset_ns`` and
  ``plots/clock/<est>/error_ns`` (the UE clock of a pseudorange run);
* ``log`` (text events: gated ranges, divergence, the end of the run and why) and ``run/<est>`` (the config
  and the summary as JSON; ``run/<est>/config`` holds the config alone).

A default blueprint is stored in the file: the 3D scene beside stacked time-series views.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from toa5g.estimators import quat_conj, quat_log, quat_mul, rot_to_quat
from toa5g.radio import atomic_output, get_deployment

TIMELINE = "time"
COLORS = {"truth": (40, 200, 80), "eskf": (30, 120, 255), "eskf-paper": (120, 80, 220), "graph": (255, 140, 0),
          "ekf": (0, 190, 200), "multilat": (200, 60, 160), "imu": (150, 150, 150), "smoothed": (255, 215, 0)}
_FALLBACK = ((220, 60, 60), (60, 60, 220), (160, 110, 40), (90, 170, 90))
_BODY_HALF_M = (0.12, 0.12, 0.03)
_OBSTACLE_COLOR = (140, 120, 100, 200)
LOS_COLORS = {True: (60, 200, 90), False: (200, 40, 40)}
"""Colours of the truth → BS links in ``world/links``: line of sight, obstructed."""


def estimator_color(name: str) -> tuple[int, int, int]:
    """The colour of an estimator's entities, the same in every recording."""
    if name in COLORS:
        return COLORS[name]
    return _FALLBACK[sum(name.encode()) % len(_FALLBACK)]


@dataclass
class RunLog:
    """What one run leaves for its recording: arrays on the run's own clock (seconds).

    Poses: ``t`` (N,), ``truth_p``/``est_p`` (N, 3), ``truth_q``/``est_q`` (N, 4) wxyz, ``est_cov_p`` (N, 3, 3)
    position covariance (NaN where the estimator gave none) or None. Ranges: ``range_t``, ``range_bs``,
    ``range_m``, ``range_sigma``, ``range_true_m`` (the true distance) and ``range_gated`` (bool: the estimator
    rejected it). ``imu_t``/``gyro``/``accel``: the IMU stream. ``reward``: term → (N,) on ``t`` (env runs).
    ``range_los`` (bool, or None: not modelled) says which links were in line of sight; ``deployment`` (a
    ``toa5g.radio.Deployment``, or None: the paper's room) draws the room, the obstacles and the BS ids.
    ``events``: (t, level, text). ``smoothed``: (t, p) of the offline smoother. ``config``/``summary``: JSON-ready.
    ``clock``: (t, estimated, true) UE clock offset [s] of a pseudorange run, or None.
    ``recording_id``: runs that differ only in the estimator should share it (default: ``name``), so their
    files open as ONE recording in the viewer (``rerun a.rrd b.rrd``) with the estimators side by side.
    """

    name: str
    estimator: str
    bs_p: np.ndarray
    t: np.ndarray
    truth_p: np.ndarray
    truth_q: np.ndarray
    est_p: np.ndarray
    est_q: np.ndarray
    est_cov_p: np.ndarray | None = None
    range_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    range_bs: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    range_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    range_sigma: np.ndarray = field(default_factory=lambda: np.zeros(0))
    range_true_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    range_gated: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    range_los: np.ndarray | None = None
    deployment: Any = None
    imu_t: np.ndarray | None = None
    gyro: np.ndarray | None = None
    accel: np.ndarray | None = None
    reward: dict[str, np.ndarray] = field(default_factory=dict)
    events: list[tuple[float, str, str]] = field(default_factory=list)
    smoothed: tuple[np.ndarray, np.ndarray] | None = None
    reference_p: np.ndarray | None = None
    config: dict[str, Any] = field(default_factory=dict)
    summary: dict[str, Any] | None = None
    recording_id: str | None = None
    clock: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None


class EpisodeRecorder:
    """Buffers one env episode step by step (plain lists) and writes it as a recording when it ends."""

    def __init__(self, path: Path, name: str, estimator: str, bs_p: np.ndarray, config: dict[str, Any],
                 deployment: Any = None) -> None:
        self.path, self.name, self.estimator, self.bs_p, self.config = path, name, estimator, bs_p, config
        self.deployment = deployment
        self.steps: list[tuple] = []  # (t, p, q, p̂, q̂, cov_p or None, terms, p_ref)
        self.ranges: list[tuple] = []  # (t, bs_id, range, sigma, true range, gated, line of sight)
        self.imu: list[tuple] = []  # (t, gyro, accel)
        self.events: list[tuple[float, str, str]] = []

    def finish(self, reason: str) -> Path | None:
        """Write the episode (``reason``: why it ended) and return the file; None if no step was taken."""
        if not self.steps:
            return None
        t, p, q, p_hat, q_hat, cov, terms, p_ref = zip(*self.steps, strict=True)
        cov_p = np.array([np.full((3, 3), np.nan) if c is None else c for c in cov])
        r = list(zip(*self.ranges, strict=True)) if self.ranges else [np.zeros(0)] * 7
        imu = list(zip(*self.imu, strict=True)) if self.imu else None
        self.events.append((float(t[-1]), "INFO" if reason in ("", "time limit") else "WARN",
                            f"episode ended: {reason or 'time limit'}"))
        log = RunLog(name=self.name, estimator=self.estimator, bs_p=self.bs_p, t=np.array(t), truth_p=np.array(p),
                     truth_q=np.array(q), est_p=np.array(p_hat), est_q=np.array(q_hat), est_cov_p=cov_p,
                     range_t=np.array(r[0], float), range_bs=np.array(r[1], int), range_m=np.array(r[2], float),
                     range_sigma=np.array(r[3], float), range_true_m=np.array(r[4], float),
                     range_gated=np.array(r[5], bool), range_los=np.array(r[6], bool),
                     deployment=self.deployment, imu_t=None if imu is None else np.array(imu[0]),
                     gyro=None if imu is None else np.array(imu[1]), accel=None if imu is None else np.array(imu[2]),
                     reward={k: np.array([x[k] for x in terms]) for k in terms[0]}, events=self.events,
                     reference_p=np.array(p_ref), config=self.config,
                     recording_id=f"{self.name} seed={self.config.get('seed')}")
        return write_recording(self.path, log)


def blueprint(estimator: str):
    """The default layout: the 3D scene beside stacked time-series views (errors, ranges, consistency, ...)."""
    import rerun.blueprint as rrb

    plots = rrb.Vertical(
        rrb.TimeSeriesView(origin="plots/error", name="position error [m]"),
        rrb.TimeSeriesView(origin="plots/residual", name="range residual per BS [m]"),
        rrb.Tabs(
            rrb.TimeSeriesView(origin="plots/consistency", name="NEES / sigma"),
            rrb.TimeSeriesView(origin="plots/range", name="ranges [m]"),
            rrb.TimeSeriesView(origin="plots/imu", name="IMU"),
            rrb.TimeSeriesView(origin="plots/reward", name="reward terms"),
            rrb.TimeSeriesView(origin="plots/clock", name="UE clock [ns]"),
            rrb.TextLogView(origin="log", name="events"),
            rrb.TextDocumentView(origin="run", name="config"),
        ),
        row_shares=[1, 1, 1],
    )
    scene = rrb.Spatial3DView(origin="world", name=f"scene: truth vs {estimator}")
    return rrb.Blueprint(rrb.Horizontal(scene, plots, column_shares=[3, 2]), collapse_panels=True)


def write_recording(path: str | os.PathLike, log: RunLog) -> Path:
    """Write ``log`` as one ``.rrd`` file with its default blueprint; returns the path."""
    import rerun as rr

    path = Path(path)
    if path.suffix != ".rrd":
        raise ValueError(f"recording path {str(path)!r}: expected a file name ending in .rrd")
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(path) as tmp:  # complete or not there: a failed write leaves no partial .rrd
        rec = rr.RecordingStream("toa5g", recording_id=log.recording_id or log.name)
        rec.save(tmp, default_blueprint=blueprint(log.estimator))
        try:
            _scene(rec, rr, log)
            if len(log.t):  # a run that failed at its first estimate leaves only the scene and its events
                _trajectories(rec, rr, log)
                _ranges(rec, rr, log)
                _series(rec, rr, log)
            _text(rec, rr, log)
        finally:
            rec.flush()
            rec.disconnect()
    return path


def _time(rr, t: np.ndarray):
    return [rr.TimeColumn(TIMELINE, duration=np.asarray(t, float))]


def _xyzw(q_wxyz: np.ndarray) -> np.ndarray:
    """Rerun takes quaternions xyzw; ours are wxyz."""
    return np.asarray(q_wxyz, float)[..., [1, 2, 3, 0]]


def _scene(rec, rr, log: RunLog) -> None:
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    room = (log.deployment or get_deployment("paper")).room  # without one: the paper's Vicon room
    center, half = room.center, room.half_size
    labels = [f"BS{k + 1}" for k in range(len(log.bs_p))] if log.deployment is None else [
        b.id for b in log.deployment.bs][:len(log.bs_p)]
    rec.log("world/room", rr.Boxes3D(centers=[center], half_sizes=[half], colors=[(160, 160, 160)],
                                     labels=["flight volume"]), static=True)
    floor = (center[0], center[1], center[2] - half[2] - 0.005)
    rec.log("world/room/floor", rr.Boxes3D(centers=[floor], half_sizes=[(half[0], half[1], 0.005)],
                                           colors=[(90, 90, 90)], fill_mode="solid"), static=True)
    rec.log("world/bs", rr.Points3D(log.bs_p, radii=0.08, colors=[(230, 30, 30)], labels=labels, show_labels=True),
            static=True)
    obstacles = () if log.deployment is None else log.deployment.obstacles
    boxes = [ob for ob in obstacles if ob.kind == "box"]
    cylinders = [ob for ob in obstacles if ob.kind == "cylinder"]
    def label(ob) -> str:
        loss = "opaque" if np.isinf(ob.penetration_loss_db) else f"{ob.penetration_loss_db:.0f} dB"
        return f"{ob.name or ob.kind} ({loss})"

    if boxes:
        rec.log("world/obstacles/boxes", rr.Boxes3D(centers=[ob.center for ob in boxes],
                                                    half_sizes=[ob.half_size for ob in boxes],
                                                    colors=[_OBSTACLE_COLOR] * len(boxes), fill_mode="solid",
                                                    labels=[label(ob) for ob in boxes]), static=True)
    if cylinders:
        rec.log("world/obstacles/cylinders", rr.Cylinders3D(centers=[ob.center for ob in cylinders],
                                                            radii=[ob.radius for ob in cylinders],
                                                            lengths=[2 * ob.half_height for ob in cylinders],
                                                            colors=[_OBSTACLE_COLOR] * len(cylinders),
                                                            fill_mode="solid",
                                                            labels=[label(ob) for ob in cylinders]), static=True)


def _trajectories(rec, rr, log: RunLog) -> None:
    for who, p, q in (("truth", log.truth_p, log.truth_q), (log.estimator, log.est_p, log.est_q)):
        color = estimator_color(who)
        rec.log(f"world/{who}/path", rr.LineStrips3D([p.astype(np.float32)], colors=[color], radii=0.01,
                                                      labels=[who]), static=True)
        rec.send_columns(f"world/{who}/body", indexes=_time(rr, log.t),
                         columns=rr.Transform3D.columns(translation=p, quaternion=_xyzw(q)))
        rec.log(f"world/{who}/body/shape", rr.Boxes3D(half_sizes=[_BODY_HALF_M], colors=[color], fill_mode="solid"),
                static=True)
    if log.reference_p is not None:
        rec.log("world/reference/path", rr.LineStrips3D([log.reference_p.astype(np.float32)], colors=[(200, 200, 200)],
                                                         radii=0.005, labels=["reference"]), static=True)
    if log.smoothed is not None:
        rec.log(f"world/{log.estimator}/smoothed", rr.LineStrips3D(
            [log.smoothed[1].astype(np.float32)], colors=[COLORS["smoothed"]], radii=0.008,
            labels=[f"{log.estimator} smoothed"]), static=True)


def _ranges(rec, rr, log: RunLog) -> None:
    if not len(log.range_t):
        return
    epochs, first = np.unique(log.range_t, return_index=True)
    counts = np.diff(np.r_[first, len(log.range_t)])
    i_est = np.clip(np.searchsorted(log.t, log.range_t), 0, len(log.t) - 1)
    p_hat = log.est_p[i_est]
    residual = log.range_m - np.linalg.norm(p_hat - log.bs_p[log.range_bs], axis=1)
    outlier = np.abs(log.range_m - log.range_true_m) > 3.0 * log.range_sigma
    colors = _residual_colors(residual / log.range_sigma)
    colors[outlier] = (255, 140, 0)
    colors[log.range_gated] = (255, 0, 0)
    labels = np.where(log.range_gated, "gated", np.where(outlier, "outlier", ""))
    strips = np.stack([log.bs_p[log.range_bs], p_hat], axis=1).astype(np.float32)
    rec.send_columns(f"world/{log.estimator}/ranges", indexes=_time(rr, epochs),
                     columns=rr.LineStrips3D.columns(strips=list(strips), colors=colors, labels=labels.tolist())
                     .partition(counts))
    if log.range_los is not None and obstacles_in(log):  # truth → BS, coloured line of sight / obstructed
        p_true = log.truth_p[i_est]
        links = np.stack([log.bs_p[log.range_bs], p_true], axis=1).astype(np.float32)
        link_colors = np.array([LOS_COLORS[bool(x)] for x in log.range_los], np.uint8)
        rec.send_columns("world/links", indexes=_time(rr, epochs),
                         columns=rr.LineStrips3D.columns(strips=list(links), colors=link_colors,
                                                         labels=np.where(log.range_los, "", "NLOS").tolist())
                         .partition(counts))
    if log.est_cov_p is not None:
        keep = np.all(np.isfinite(log.est_cov_p[i_est[first]]), axis=(1, 2))
        cov = log.est_cov_p[i_est[first]][keep]
        vals, vecs = np.linalg.eigh(cov)
        vecs[np.linalg.det(vecs) < 0, :, 2] *= -1.0  # a proper rotation
        rec.send_columns(f"world/{log.estimator}/covariance", indexes=_time(rr, epochs[keep]),
                         columns=rr.Ellipsoids3D.columns(centers=p_hat[first][keep],
                                                         half_sizes=3.0 * np.sqrt(np.maximum(vals, 0.0)),
                                                         quaternions=_xyzw(rot_to_quat(vecs)),
                                                         colors=[estimator_color(log.estimator)] * int(keep.sum())))
    for k in np.unique(log.range_bs):
        sel = log.range_bs == k
        _scalars(rec, rr, f"plots/range/bs{k + 1}", log.range_t[sel], log.range_m[sel])
        _scalars(rec, rr, f"plots/residual/{log.estimator}/bs{k + 1}", log.range_t[sel], residual[sel])


def obstacles_in(log: RunLog) -> bool:
    return log.deployment is not None and bool(log.deployment.obstacles)


def _scalars(rec, rr, path: str, t: np.ndarray, values: np.ndarray) -> None:
    rec.send_columns(path, indexes=_time(rr, t), columns=rr.Scalars.columns(scalars=np.asarray(values, float)))


def _series(rec, rr, log: RunLog) -> None:
    est = log.estimator
    err = log.est_p - log.truth_p
    for i, axis in enumerate("xyz"):
        _scalars(rec, rr, f"plots/error/{est}/{axis}", log.t, err[:, i])
    sq = np.sum(err ** 2, axis=1)
    _scalars(rec, rr, f"plots/error/{est}/norm", log.t, np.sqrt(sq))
    _scalars(rec, rr, f"plots/error/{est}/running_ate", log.t, np.sqrt(np.cumsum(sq) / np.arange(1, len(sq) + 1)))
    for series in ("norm", "running_ate"):
        rec.log(f"plots/error/{est}/{series}", rr.SeriesLines(colors=[estimator_color(est)], names=[
            f"{est} {series.replace('_', ' ')}"]), static=True)
    att = np.degrees(np.linalg.norm(quat_log(quat_mul(quat_conj(log.est_q), log.truth_q)), axis=1))
    _scalars(rec, rr, f"plots/error/{est}/attitude_deg", log.t, att)
    if log.est_cov_p is not None:
        ok = np.all(np.isfinite(log.est_cov_p), axis=(1, 2))
        nees = np.einsum("ni,ni->n", err[ok], np.linalg.solve(log.est_cov_p[ok], err[ok][:, :, None])[:, :, 0])
        _scalars(rec, rr, f"plots/consistency/{est}/nees_position", log.t[ok], nees)
        _scalars(rec, rr, f"plots/consistency/{est}/sigma_position_m", log.t[ok],
                 np.sqrt(np.trace(log.est_cov_p[ok], axis1=1, axis2=2)))
    if log.imu_t is not None:
        for name, data in (("gyro", log.gyro), ("accel", log.accel)):
            for i, axis in enumerate("xyz"):
                _scalars(rec, rr, f"plots/imu/{name}/{axis}", log.imu_t, data[:, i])
    for term, values in log.reward.items():
        _scalars(rec, rr, f"plots/reward/{est}/{term}", log.t, values)
    if log.clock is not None:
        t, estimated, true = (np.asarray(a, float) for a in log.clock)
        _scalars(rec, rr, f"plots/clock/{est}/offset_ns", t, estimated * 1e9)
        _scalars(rec, rr, "plots/clock/truth/offset_ns", t, true * 1e9)
        _scalars(rec, rr, f"plots/clock/{est}/error_ns", t, (estimated - true) * 1e9)


def _text(rec, rr, log: RunLog) -> None:
    gated = [(float(t), "WARN", f"range from BS{k + 1} gated by the estimator")
             for t, k in zip(log.range_t[log.range_gated], log.range_bs[log.range_gated], strict=True)]
    ev = sorted(log.events + gated)
    if ev:
        rec.send_columns("log", indexes=_time(rr, [e[0] for e in ev]),
                         columns=rr.TextLog.columns(text=[e[2] for e in ev], level=[e[1] for e in ev]))
    doc = {"run": log.name, "estimator": log.estimator, "config": log.config, "summary": log.summary}
    text = json.dumps(doc, indent=2, default=str)
    rec.log(f"run/{log.estimator}", rr.TextDocument(f"```json\n{text}\n```", media_type=rr.MediaType.MARKDOWN),
            static=True)
    rec.log(f"run/{log.estimator}/config", rr.AnyValues(config_json=json.dumps(log.config, default=str)), static=True)


def _residual_colors(normalized: np.ndarray) -> np.ndarray:
    """Green at 0 sigma to blue (short) / magenta (long) at 3 sigma and beyond."""
    a = np.clip(np.abs(normalized) / 3.0, 0.0, 1.0)[:, None]
    far = np.where(normalized[:, None] < 0, np.array([[40, 80, 255]]), np.array([[230, 40, 230]]))
    return ((1.0 - a) * np.array([[60, 210, 90]]) + a * far).astype(np.uint8)
