"""Plausibility checks of a dataset: do the IMU and the ground truth describe the same flight, in the units we read?

A file can parse cleanly and still be wrong: quaternion columns in the other order, a gyro in deg/s, an
accelerometer in g, a ground-truth row hundreds of metres off. Each of these gave a confident, wrong ATE. The
checks here compare the streams with each other and with physics, cheaply enough to run on every load:

* ground truth: no jump faster than ``MAX_SPEED_MPS`` between consecutive rows;
* gyro vs ground truth: the RMS rates agree (a ratio near 57 is a gyro in deg/s), and each axis follows the
  ground truth's body rate on that axis (swapped or negated columns follow another);
* gravity vs attitude: in 1 s windows the mean accelerometer reading points where the ground-truth attitude
  puts R_WBᵀ(a_WB − g) (quaternions in the wrong order or frame put it tens of degrees off; a good ground
  truth is within a few degrees);
* time: the IMU overlaps the ground truth, and its gaps longer than ``MAX_GAP_PERIODS`` samples are named;
* thrust axis (a trajectory without an IMU): a multirotor's specific force R_WBᵀ(a − g) stays along its thrust
  axis, so in 1 s windows its body-frame direction hardly moves (the shared EuRoC ground truths: a median
  0.7-0.9° from the mean axis); read in the wrong quaternion order it wanders 15-20°, and where the other order
  brings it back within ``MAX_THRUST_SPREAD_DEG`` that is an error naming the order.

``check_sequence`` returns findings; ``raise_on_errors`` turns the errors into one ``DatasetError``. ``toa5g check
PATH`` prints them all.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toa5g.estimators import G_W, quat_to_rot

from ._datasets import DatasetError
from ._imu import ImuData
from ._trajectory import Kinematics, Motion, Trajectory, continuous_quaternions

MAX_SPEED_MPS = 20.0  # a ground-truth step faster than this is a jump, not a flight (indoor MAVs: < 5 m/s)
MAX_GRAVITY_ANGLE_DEG = 15.0  # EuRoC's TUM ground truth sits 2.7° off the accelerometer's gravity (vicon2gt 0.8°)
MAX_GAP_PERIODS = 5.0
MIN_AXIS_CORRELATION = 0.8  # gyro axis vs ground-truth body rate, 0.1 s means (the shared sequences: 1.00)
MAX_THRUST_SPREAD_DEG = 5.0  # median angle of the 1 s specific force from the mean thrust axis (EuRoC: < 1°)
_REORDERINGS = {"x y z w": [3, 0, 1, 2], "w x y z": [1, 2, 3, 0]}  # the file's real order -> our w x y z


@dataclass(frozen=True)
class Finding:
    """One check's outcome: ``level`` ``ok``, ``warning`` or ``error``, the check's name and what it saw."""

    level: str
    check: str
    message: str


def check_sequence(ground_truth: Trajectory, imu: ImuData | None, motion: Motion | None = None,
                   source: str = "") -> list[Finding]:
    """Every check on a ground truth and its IMU (``motion``, the ground truth's spline, for the rates and, without
    an IMU, the thrust axis)."""
    where = f"{source}: " if source else ""
    out = [_jumps(ground_truth, where)]
    if imu is not None:
        out += _overlap(ground_truth, imu, where)  # (the accelerometer's units are checked as it is read)
        if motion is not None:
            out += _against_truth(imu, motion, where)
    elif motion is not None:
        out.append(_thrust_axis(ground_truth, motion, where))
    return out


def raise_on_errors(findings: list[Finding]) -> None:
    """One ``DatasetError`` with every error finding (warnings pass)."""
    errors = [f.message for f in findings if f.level == "error"]
    if errors:
        raise DatasetError("; ".join(errors))


def format_findings(findings: list[Finding]) -> str:
    """One line per finding: ``  ok       gravity vs attitude: ...``."""
    return "\n".join(f"  {f.level:8s} {f.check}: {f.message}" for f in findings)


def _jumps(gt: Trajectory, where: str) -> Finding:
    step = np.linalg.norm(np.diff(gt.p_WB, axis=0), axis=1)
    speed = step / np.diff(gt.t)
    k = int(np.argmax(speed))
    if speed[k] > MAX_SPEED_MPS:
        return Finding("error", "ground-truth jumps", f"{where}the ground truth moves {step[k]:.2f} m between "
                       f"t = {gt.t[k]:.3f} and {gt.t[k + 1]:.3f} s (samples {k} and {k + 1}: {speed[k]:.0f} m/s, "
                       f"more than {MAX_SPEED_MPS:g}); a corrupt row, or positions in mm?")
    return Finding("ok", "ground-truth jumps", f"fastest step {speed.max():.2f} m/s")


def _overlap(gt: Trajectory, imu: ImuData, where: str) -> list[Finding]:
    dt = np.diff(imu.t)
    period = float(np.median(dt))
    gaps = np.flatnonzero(dt > MAX_GAP_PERIODS * period)
    out = []
    covered = (min(imu.t[-1], gt.t[-1]) - max(imu.t[0], gt.t[0])) / (gt.t[-1] - gt.t[0])
    if covered < 0.5:
        out.append(Finding("error", "time overlap", f"{where}the IMU covers {100 * max(covered, 0):.0f} % of the "
                           f"ground truth's {gt.t[-1] - gt.t[0]:.1f} s; is it another sequence's?"))
    else:
        out.append(Finding("ok", "time overlap", f"the IMU covers {100 * min(covered, 1):.0f} % of the ground truth"))
    if len(gaps):
        listed = ", ".join(f"{imu.t[i]:.3f}..{imu.t[i + 1]:.3f} s" for i in gaps[:3])
        out.append(Finding("warning", "IMU gaps", f"{where}{len(gaps)} gaps longer than {MAX_GAP_PERIODS:g} IMU "
                           f"periods ({period * 1e3:.1f} ms): {listed}" + (" ..." if len(gaps) > 3 else "")))
    return out


def _against_truth(imu: ImuData, motion: Motion, where: str) -> list[Finding]:
    inside = (imu.t >= motion.t_start) & (imu.t <= motion.t_end)
    t, w, a = imu.t[inside], imu.w_WB_B[inside], imu.aproper_WB_B[inside]
    if len(t) < 400:
        return [Finding("warning", "IMU vs ground truth", f"{where}only {len(t)} IMU samples within the ground "
                        "truth; the rate and gravity checks need 2 s")]
    truth = motion.evaluate(t)
    out = []
    rms_imu = float(np.sqrt(np.mean(np.sum(w ** 2, axis=1))))
    rms_gt = float(np.sqrt(np.mean(np.sum(truth.w_WB_B ** 2, axis=1))))
    ratio = rms_imu / max(rms_gt, 1e-9)
    if rms_gt > 0.05 and 30.0 < ratio < 90.0:
        out.append(Finding("error", "gyro units", f"{where}the gyro turns {ratio:.0f}× faster than the ground "
                           "truth: it is in deg/s; multiply the gyro columns by π/180"))
    elif rms_gt > 0.05 and not 0.33 < ratio < 3.0:
        out.append(Finding("error", "gyro units", f"{where}the gyro's RMS rate {rms_imu:.3g} rad/s does not match the "
                           f"ground truth's {rms_gt:.3g} rad/s; wrong unit, or another sequence?"))
    else:
        out.append(Finding("ok", "gyro units", f"RMS rate {rms_imu:.2f} rad/s vs ground truth {rms_gt:.2f} rad/s"))
    if rms_gt > 0.05:
        out.append(_gyro_axes(w, truth.w_WB_B, where))
    f_gt = np.einsum("nji,nj->ni", truth.R_WB, truth.a_WB - G_W)  # R_WBᵀ(a − g): what an ideal IMU reads
    window = max(1, round(1.0 / float(np.median(np.diff(t)))))  # 1 s means: rotor vibration averages out
    mean_imu, mean_gt = _window_means(a, window), _window_means(f_gt, window)
    cos = np.sum(mean_imu * mean_gt, axis=1) / (np.linalg.norm(mean_imu, axis=1) * np.linalg.norm(mean_gt, axis=1))
    angle = float(np.degrees(np.median(np.arccos(np.clip(cos, -1.0, 1.0)))))
    if angle > MAX_GRAVITY_ANGLE_DEG:
        out.append(Finding("error", "gravity vs attitude", f"{where}the ground-truth attitude puts gravity "
                           f"{angle:.0f}° from where the accelerometer sees it (median of 1 s windows): quaternion "
                           "columns in the wrong order (TUM is qx qy qz qw, ASL qw qx qy qz), or another frame's "
                           "pose?"))
    else:
        out.append(Finding("ok", "gravity vs attitude", f"median {angle:.1f}° between the accelerometer's and the "
                           "ground truth's gravity"))
    return out


def _gyro_axes(w_imu: np.ndarray, w_gt: np.ndarray, where: str) -> Finding:
    """Each gyro axis against the ground truth's body rates (0.1 s means, correlation): the shared sequences match
    axis for axis at 1.00; swapped or negated columns move the 1.00 off the diagonal or flip its sign."""
    k = 20
    means = [np.stack([np.convolve(x[:, i], np.ones(k) / k, "valid") for i in range(3)], axis=1) for x in (w_imu, w_gt)]
    a, b = (m - m.mean(axis=0) for m in means)
    corr = (a.T @ b) / np.maximum(np.outer(np.linalg.norm(a, axis=0), np.linalg.norm(b, axis=0)), 1e-12)
    names = "xyz"
    for i in range(3):
        j = int(np.argmax(np.abs(corr[i])))
        if corr[i, i] < MIN_AXIS_CORRELATION and abs(corr[i, j]) >= MIN_AXIS_CORRELATION:
            sign = "-" if corr[i, j] < 0 else ""
            return Finding("error", "gyro axes", f"{where}the gyro's {names[i]} axis follows the ground truth's "
                           f"{sign}{names[j]} rate (correlation {corr[i, j]:.2f}; its own {names[i]}: "
                           f"{corr[i, i]:.2f}): gyro columns swapped or negated, or the ground truth is in another "
                           "body frame")
    diagonal = np.diag(corr)
    if diagonal.min() < MIN_AXIS_CORRELATION:
        return Finding("warning", "gyro axes", f"{where}gyro axis {names[int(np.argmin(diagonal))]} matches the ground "
                       f"truth at correlation {diagonal.min():.2f} only (others {np.round(diagonal, 2).tolist()})")
    return Finding("ok", "gyro axes", f"each axis follows the ground truth's (correlation "
                   f"{', '.join(f'{c:.2f}' for c in diagonal)})")


def _window_means(x: np.ndarray, window: int) -> np.ndarray:
    """(N // window, 3) means of consecutive ``window``-sample blocks of ``x`` (N, 3) (a partial last block dropped)."""
    n = len(x) // window * window
    return x[:n].reshape(-1, window, 3).mean(axis=1)


def _thrust_spread_deg(truth: Kinematics, R_WB: np.ndarray) -> float:
    """Median angle [deg] of the 1 s mean specific force R_WBᵀ(a − g), in the body frame of the attitudes ``R_WB``
    along ``truth`` (sampled at 200 Hz), from its mean direction."""
    mean = _window_means(np.einsum("nji,nj->ni", R_WB, truth.a_WB - G_W), 200)
    unit = mean / np.maximum(np.linalg.norm(mean, axis=1, keepdims=True), 1e-9)
    axis = unit.mean(axis=0)
    axis /= max(float(np.linalg.norm(axis)), 1e-9)
    return float(np.degrees(np.median(np.arccos(np.clip(unit @ axis, -1.0, 1.0)))))


def _thrust_axis(gt: Trajectory, motion: Motion, where: str) -> Finding:
    if motion.t_end - motion.t_start < 4.0:
        return Finding("ok", "thrust axis", "flight shorter than 4 s: not checked")
    truth = motion.evaluate(np.arange(motion.t_start, motion.t_end, 0.005))
    spread = _thrust_spread_deg(truth, truth.R_WB)
    if spread <= MAX_THRUST_SPREAD_DEG:
        return Finding("ok", "thrust axis", f"the specific force stays {spread:.1f}° (median) from the body's "
                       "thrust axis")
    q = continuous_quaternions(gt.q_WB)

    def reread(order: list[int]) -> np.ndarray:  # the file's attitudes in another column order, on truth's grid
        q_t = np.stack([np.interp(truth.t, gt.t, q[:, i]) for i in order], axis=1)
        return quat_to_rot(q_t / np.linalg.norm(q_t, axis=1, keepdims=True))

    other = {name: _thrust_spread_deg(truth, reread(order)) for name, order in _REORDERINGS.items()}
    best = min(other, key=other.get)
    text = (f"{where}the specific force R_WBᵀ(a − g) wanders {spread:.0f}° (median of 1 s windows) around the "
            "body's thrust axis, where a multirotor's stays within a few degrees")
    if other[best] <= MAX_THRUST_SPREAD_DEG:
        return Finding("error", "thrust axis", f"{text}; read as {best} it stays within {other[best]:.1f}°: the "
                       f"file's quaternion columns look like {best} order, but TUM is qx qy qz qw and ASL qw qx qy qz; "
                       "reorder the columns")
    return Finding("warning", "thrust axis", f"{text}: not a multirotor's flight, or an attitude in another frame?")
