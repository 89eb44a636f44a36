"""A run's sensor streams and truth in the formats other tools read, and the recorded ranges read back.

``export_run`` writes one folder::

    mav0/imu0/data.csv                       EuRoC ASL: #timestamp [ns], w_RS_S_x..z [rad s^-1], a_RS_S_x..z [m s^-2]
    mav0/imu0/sensor.yaml                    the IMU's noise densities and rate (the ASL keys)
    mav0/state_groundtruth_estimate0/data.csv  EuRoC ASL ground truth (17 columns; biases 0: not modelled there)
    mav0/toa0/data.csv                       #timestamp [ns], bs_id, range [m], sigma [m], quantization [m],
                                             kind (``toa5g.radio.MEASUREMENT_KINDS``; optional, ``toa`` when
                                             absent), t [s] (optional: the epoch time on the run's clock to full
                                             precision; the ns stamp rounds it, and the filters notice sub-ns
                                             shifts: V1_03's ESKF ATE moves from 0.17388 to 0.17412 m when its
                                             range times are rounded to whole ns), ref_id and sigma_ref [m]
                                             (optional, with t: a ``tdoa`` row's reference BS and its σ; -1 and 0
                                             for the other kinds)
    mav0/toa0/truth.csv                      #timestamp [ns], bs_id, true_range [m], los, first_to_max, snr_db,
                                             peak_index (for scoring only; los -1: not modelled; peak_index -1:
                                             no receiver diagnostics, then first_to_max and snr_db are 0)
    mav0/toa0/sensor.yaml                    the deployment (room, BS positions by bs_id, radio setup) as a
                                             deployment file: ``toa5g.radio.Deployment.load`` reads it
    tum/truth.txt, tum/<estimator>.txt, tum/<estimator>_smoothed.txt   TUM (``save_tum``, 9 decimals; evo_ape tum
                                             truth.txt eskf.txt)
    ranges.csv                               one tidy row per range: t [s], bs_id, bs, range_m, sigma_m,
                                             quantization_m, true_range_m, error_m, los
    initial_state.json                       the state the run's estimator started from (t [s] on the run's clock,
                                             p_WB, q_WB (w, x, y, z), v_WB, b_g, b_a), for a replay that starts
                                             where the run did (``load_initial_state``)
    bag/                                     with ``bag=``: a ROS 2 bag of the same streams (``export_bag``)

Stamps are the run's dataset clock in integer nanoseconds (t0_ns + round(t·1e9)); the csv values are written as
their shortest round-trip text, so a EuRoC replay's IMU and ASL ground truth come back bit for bit (a TUM ground truth's
float-second stamps round to whole ns; a built-in flight comes back as the spline through its samples, not its
formula). The folder is a EuRoC sequence:
``toa5g replay --sequence DIR --imu real --radio file`` replays it through our estimators with the recorded ranges
(``load_toa``) instead of simulated ones, starting from the recorded initial state, and a user's own ``mav0/toa0/``
in this layout (with a deployment file as its sensor.yaml) replays the same way (from the ground truth at the first
IMU sample when there is no initial_state.json). A closed-loop flight replays to the same bits: its IMU stamps are
whole ns on its own clock (``ToA5GHoverEnv``), so the estimator reads the same times, samples, ranges and initial
state as in the loop.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np

from toa5g.estimators import InitialState
from toa5g.radio import (
    MEASUREMENT_KINDS,
    Deployment,
    DeploymentError,
    RangeMeasurement,
    ToaDiagnostics,
    write_text_atomic,
)

from ._datasets import DatasetError, ns_stamps, read_table, save_tum
from ._imu import BIAS0_KEYS, ImuData, ImuProfile

INITIAL_STATE_FILE = "initial_state.json"
TOA_HEADER = "#timestamp [ns],bs_id,range [m],sigma [m],quantization [m],kind,t [s],ref_id,sigma_ref [m]"
TRUTH_HEADER = "#timestamp [ns],bs_id,true_range [m],los,first_to_max,snr_db,peak_index"
IMU_HEADER = ("#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
              "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]")
GT_HEADER = ("#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], "
             "v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], b_w_RS_S_x [rad s^-1], "
             "b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], "
             "b_a_RS_S_z [m s^-2]")


def _text(column: np.ndarray) -> np.ndarray:
    """Each value as text that reads back to the same number: integers as they are, floats as NumPy's shortest
    round-trip repr (converted in C, several times faster than formatting each value in Python)."""
    column = np.asarray(column)
    if column.dtype.kind == "U":
        return column
    return column.astype(str) if column.dtype.kind in "iub" else column.astype(np.float64).astype(str)


def _table(path: Path, header: str, stamps: np.ndarray, columns: list[np.ndarray]) -> Path:
    """A csv of integer stamps and columns (exact round-trip text), written by rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    rows = zip(*(_text(c) for c in (stamps, *columns)), strict=True)
    return write_text_atomic(path, header + "\n" + "".join(",".join(row) + "\n" for row in rows))


def export_run(folder: str | Path, *, imu: ImuData, truth_t: np.ndarray, truth_p: np.ndarray,
               truth_q: np.ndarray, truth_v: np.ndarray, ranges: list[RangeMeasurement], true_range_m: np.ndarray,
               deployment: Deployment, t0_ns: int, estimates: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
               profile: ImuProfile | None = None, bag: str | None = None,
               initial: InitialState | None = None) -> list[Path]:
    """Write a run as the folder of the module docstring; returns the files written.

    Args:
        imu: the IMU stream the estimator got. truth_t/p/q/v: the ground truth to write (a replay: its reference;
            a flight: the true state at each IMU tick). ranges / true_range_m: every range and its true distance.
        deployment: the site (its BS order is ``bs_id``). t0_ns: the dataset clock of t = 0 [ns].
        estimates: name → (t, p_WB, q_WB) of each trajectory to write as TUM (``eskf``, ``eskf_smoothed``, ...).
        profile: the IMU's noise densities for sensor.yaml (default: the stream's own, else none written).
        bag: also write a ROS 2 bag there as ``bag/`` (``mcap`` or ``sqlite3`` storage; ``export_bag``).
        initial: the state the run's estimator started from (written as initial_state.json).
    """
    folder = Path(folder).expanduser()
    if bag is not None:
        _new_bag_path(folder / "bag")  # before any file is written
    mav0 = folder / "mav0"
    written = [_table(mav0 / "imu0" / "data.csv", IMU_HEADER, ns_stamps(t0_ns, imu.t),
                      [imu.w_WB_B[:, k] for k in range(3)] + [imu.aproper_WB_B[:, k] for k in range(3)])]
    profile = profile or imu.profile
    if profile is not None:
        yaml = "\n".join([f"comment: {profile.name}", "sensor_type: imu", f"rate_hz: {profile.rate_hz:.17g}",
                          *(f"{k}: {getattr(profile, k):.17g}" for k in (
                              "gyroscope_noise_density", "gyroscope_random_walk", "accelerometer_noise_density",
                              "accelerometer_random_walk", *BIAS0_KEYS) if getattr(profile, k) is not None)])
        written.append(write_text_atomic(mav0 / "imu0" / "sensor.yaml", yaml + "\n"))
    zeros = np.zeros(len(truth_t))
    written.append(_table(mav0 / "state_groundtruth_estimate0" / "data.csv", GT_HEADER, ns_stamps(t0_ns, truth_t),
                          [truth_p[:, k] for k in range(3)] + [truth_q[:, k] for k in range(4)]
                          + [truth_v[:, k] for k in range(3)] + [zeros] * 6))
    t_r = np.array([z.t for z in ranges], float)
    bs = np.array([z.bs_id for z in ranges], int)
    r = np.array([z.range for z in ranges], float)
    stamps = ns_stamps(t0_ns, t_r)
    written.append(_table(mav0 / "toa0" / "data.csv", TOA_HEADER, stamps,
                          [bs, r, np.array([z.sigma for z in ranges], float),
                           np.array([z.quantization_m for z in ranges], float),
                           np.array([z.kind for z in ranges], dtype=str), t_r,
                           np.array([-1 if z.ref_id is None else z.ref_id for z in ranges], int),
                           np.array([z.sigma_ref for z in ranges], float)]))
    diag = [z.diagnostics for z in ranges]
    written.append(_table(mav0 / "toa0" / "truth.csv", TRUTH_HEADER, stamps,
                          [bs, np.asarray(true_range_m, float),
                           np.array([-1 if z.los is None else int(z.los) for z in ranges]),
                           np.array([0.0 if d is None else d.first_to_max for d in diag]),
                           np.array([0.0 if d is None else d.snr_db for d in diag]),
                           np.array([-1 if d is None else d.peak_index for d in diag])]))
    written.append(deployment.save(mav0 / "toa0" / "sensor.yaml"))
    (folder / "tum").mkdir(parents=True, exist_ok=True)
    for name, (t, p, q) in {"truth": (truth_t, truth_p, truth_q), **estimates}.items():
        save_tum(folder / "tum" / f"{name}.txt", t, p, q, t0_ns)
        written.append(folder / "tum" / f"{name}.txt")
    names = [b.id for b in deployment.bs]
    tidy = [["t", "bs_id", "bs", "kind", "ref_id", "range_m", "sigma_m", "quantization_m", "true_range_m", "error_m",
             "los"]]
    for z, true in zip(ranges, np.asarray(true_range_m, float).tolist(), strict=True):
        tidy.append([f"{z.t:.9f}", z.bs_id, names[z.bs_id] if z.bs_id < len(names) else "", z.kind,
                     "" if z.ref_id is None else z.ref_id, f"{z.range:.17g}", f"{z.sigma:.17g}",
                     f"{z.quantization_m:.17g}", f"{true:.17g}", f"{z.range - true:.17g}",
                     "" if z.los is None else str(z.los).lower()])
    written.append(_csv(folder / "ranges.csv", tidy))
    if initial is not None:
        written.append(write_text_atomic(folder / INITIAL_STATE_FILE, json.dumps({
            "comment": "the state the run's estimator started from; t [s] on the run's clock (t0_ns + t*1e9 ns), "
                       "q_WB as w, x, y, z",
            "t0_ns": int(t0_ns), "t": float(initial.t),
            **{k: getattr(initial, k).tolist() for k in ("p_WB", "q_WB", "v_WB", "b_g", "b_a")}}, indent=1) + "\n"))
    if bag is not None:
        written.append(export_bag(folder / "bag", storage=bag, imu=imu if imu.profile else ImuData(
            imu.t, imu.w_WB_B, imu.aproper_WB_B, profile), truth_t=truth_t, truth_p=truth_p, truth_q=truth_q,
            ranges=ranges, deployment=deployment, t0_ns=t0_ns, estimates=estimates))
    return written


def _csv(path: Path, rows: list[list[Any]]) -> Path:
    import io

    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerows(rows)
    return write_text_atomic(path, buffer.getvalue())


def toa_folder(sequence: str | Path) -> Path:
    """The ``mav0/toa0`` folder of a sequence folder (or of ``mav0`` itself)."""
    folder = Path(sequence).expanduser()
    return (folder if folder.name == "mav0" else folder / "mav0") / "toa0"


def load_toa(sequence: str | Path, t0_ns: int) -> tuple[list[RangeMeasurement], Deployment]:
    """The ranges recorded in a sequence's ``mav0/toa0/`` (``data.csv`` + its deployment ``sensor.yaml``) on the
    clock of ``t0_ns``, time then BS ordered, with the diagnostics and LOS flags of ``truth.csv`` when it is there;
    and the deployment. DatasetError (what is missing or wrong, with file and line) otherwise."""
    toa = toa_folder(sequence)
    data, yaml_path = toa / "data.csv", toa / "sensor.yaml"
    for path in (data, yaml_path):
        if not path.is_file():
            raise DatasetError(f"{path}: not found; --radio file replays the ranges recorded in a sequence's "
                               "mav0/toa0/ (data.csv and the deployment as sensor.yaml, as toa5g export writes them)")
    try:
        deployment = Deployment.load(yaml_path)
    except DeploymentError as exc:
        raise DatasetError(f"{yaml_path}: not a deployment file: {exc}") from None
    width = _first_row_width(data)
    if width not in (0, 5, 6, 7, 9):  # 0: no data row, which read_table reports
        raise DatasetError(f"{data}: toa0 ranges need 5 columns (timestamp [ns], bs_id, range, sigma, quantization), "
                           f"6 (and kind), 7 (and t [s]) or 9 (and ref_id, sigma_ref), found {width}")
    a, lines, stamps = read_table(data, width, "toa0 ranges", ns_stamps=True,
                                  words={5: MEASUREMENT_KINDS} if width > 5 else None)
    bs = a[:, 1]
    k = len(deployment.bs)
    bad = (bs != np.round(bs)) | (bs < 0) | (bs >= k)
    if bad.any():
        i = int(np.argmax(bad))
        raise DatasetError(f"{data}:{lines[i]}: bs_id {a[i, 1]:g} is not a BS of {yaml_path} (0..{k - 1})")
    if np.any(np.diff(stamps) < 0):
        i = int(np.argmax(np.diff(stamps) < 0)) + 1
        raise DatasetError(f"{data}:{lines[i]}: timestamps go back in time; sort the rows by time")
    diag: dict[tuple[int, int], tuple] = {}
    truth = toa / "truth.csv"
    if truth.is_file():
        b, _, s2 = read_table(truth, 7, "toa0 truth", ns_stamps=True)
        diag = {(int(s), int(row[1])): (row[3], row[4], row[5], row[6]) for s, row in zip(s2.tolist(), b,
                                                                                          strict=True)}
    p_WA = deployment.p_WA
    out = []
    for stamp, row, line in zip(stamps.tolist(), a, lines.tolist(), strict=True):
        i = int(row[1])
        los, ratio, snr, peak = diag.get((int(stamp), i), (-1, 0.0, 0.0, -1))
        d = None if peak < 0 else ToaDiagnostics(int(peak), float(ratio), float(snr))
        t = float(row[6]) if len(row) >= 7 else (stamp - t0_ns) * 1e-9
        kind = MEASUREMENT_KINDS[int(row[5])] if len(row) > 5 else "toa"
        ref, sigma_ref = (int(row[7]), float(row[8])) if len(row) == 9 else (-1, 0.0)
        if kind == "tdoa" and not (0 <= ref < k and ref != i and sigma_ref > 0):
            raise DatasetError(f"{data}:{line}: a tdoa row needs ref_id (another BS of {yaml_path}, 0..{k - 1}) and "
                               f"sigma_ref > 0, got ref_id {row[7] if len(row) == 9 else 'none'} and sigma_ref "
                               f"{sigma_ref:g}")
        out.append(RangeMeasurement(t, i, p_WA[i], float(row[2]), float(row[3]), d, float(row[4]),
                                    None if los < 0 else bool(los), kind=kind,
                                    ref_id=ref if kind == "tdoa" else None,
                                    p_WA_ref=p_WA[ref] if kind == "tdoa" else None,
                                    sigma_ref=sigma_ref if kind == "tdoa" else 0.0))
    return out, deployment


def recorded_true_ranges(sequence: str | Path, t0_ns: int, ranges: list[RangeMeasurement]) -> np.ndarray | None:
    """Each recorded range's noise-free value from ``mav0/toa0/truth.csv`` (clock terms included: what the
    exporting run knew), aligned with ``ranges`` (``load_toa``'s); None without the file or with a row it lacks."""
    truth = toa_folder(sequence) / "truth.csv"
    if not truth.is_file() or not ranges:
        return None
    b, _, stamps = read_table(truth, 7, "toa0 truth", ns_stamps=True)
    table = {(int(s), int(row[1])): float(row[2]) for s, row in zip(stamps.tolist(), b, strict=True)}
    keys = zip(ns_stamps(t0_ns, np.array([z.t for z in ranges], float)).tolist(), (z.bs_id for z in ranges),
               strict=True)
    values = [table.get(key) for key in keys]
    return None if any(v is None for v in values) else np.array(values)


def load_initial_state(sequence: str | Path, t0_ns: int) -> InitialState | None:
    """The state a recorded run's estimator started from (``initial_state.json`` beside ``mav0/``), on the clock of
    ``t0_ns``; None when the folder has none. DatasetError when it cannot be read."""
    folder = Path(sequence).expanduser()
    path = (folder.parent if folder.name == "mav0" else folder) / INITIAL_STATE_FILE
    if not path.is_file():
        return None
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        t = float(doc["t"]) + (int(doc.get("t0_ns", t0_ns)) - t0_ns) * 1e-9
        return InitialState(t=t, **{k: doc[k] for k in ("p_WB", "q_WB", "v_WB", "b_g", "b_a")})
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError) as exc:
        raise DatasetError(f"{path}: not an initial state ({type(exc).__name__}: {exc}); expected JSON with t, t0_ns, "
                           "p_WB (3), q_WB (4, w first), v_WB, b_g, b_a (3 each), as toa5g export writes it") from None


def _first_row_width(path: Path) -> int:
    """The number of comma-separated fields of the first data row (0 for a file without one)."""
    with open(path, encoding="utf-8") as f:
        for line in f:
            text = line.strip()
            if text and not text.startswith("#") and (text[0].isdigit() or text[0] in "+-."):
                return len(text.split(","))
    return 0


TOA_RANGE_MSG = """\
# toa5g_msgs/msg/ToaRange: one 5G range-type measurement from the UE antenna to a base station.
# header.frame_id is the BS frame (its pose in /tf_static, child of "world"); header.stamp the ToA epoch.
std_msgs/Header header
uint16 bs_id          # the BS's row in the deployment (mav0/toa0/sensor.yaml)
float64 range         # c * ToA [m] (kind toa); with the UE clock in it (pseudorange); the difference to ref_id's (tdoa)
float64 sigma         # 1-sigma of the range error the radio model declares [m]
float64 quantization  # width of the range cell for a quantized range, else 0 [m]
string kind           # toa, pseudorange, tdoa or rtt
int16 ref_id          # a tdoa row's reference BS, else -1
float64 sigma_ref     # the reference's 1-sigma [m] (tdoa), else 0
"""
"""The bag's range message (``toa5g_msgs/msg/ToaRange``); its definition is stored in the bag with the topic."""

BAG_STORAGE = ("mcap", "sqlite3")


def export_bag(path: str | Path, *, storage: str, imu: ImuData, truth_t: np.ndarray, truth_p: np.ndarray,
               truth_q: np.ndarray, ranges: list[RangeMeasurement], deployment: Deployment, t0_ns: int,
               estimates: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]) -> Path:
    """A ROS 2 bag (rosbag2, ``mcap`` or ``sqlite3`` storage) of a run, written with ``rosbags`` (no ROS needed).

    Topics: ``/imu`` (sensor_msgs/Imu, frame ``imu``, covariances from the IMU's white-noise densities, no
    orientation), ``/ground_truth/pose`` and ``/<estimate>/pose`` (geometry_msgs/PoseStamped, frame ``world``),
    ``/toa`` (toa5g_msgs/ToaRange, ``TOA_RANGE_MSG``) and ``/tf_static`` (tf2_msgs/TFMessage: ``world`` → ``bs<k>``
    for every BS). Stamps are the run's dataset clock, as in the ASL files.
    """
    try:
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    except ImportError:
        raise ImportError('the ROS 2 bag export needs rosbags: pip install "toa5g[ros]"') from None
    if storage not in BAG_STORAGE:
        raise ValueError(f"bag storage must be one of {', '.join(BAG_STORAGE)}, got {storage!r}")
    path = _new_bag_path(Path(path).expanduser())
    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(TOA_RANGE_MSG, "toa5g_msgs/msg/ToaRange"))
    T = store.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    Vec, Quat, Point = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"], T["geometry_msgs/msg/Point"]

    def header(ns: int, frame: str):
        return Header(stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id=frame)

    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        def connection(topic: str, msgtype: str):
            return writer.add_connection(topic, msgtype, typestore=store)

        tf = connection("/tf_static", "tf2_msgs/msg/TFMessage")
        first = int(ns_stamps(t0_ns, imu.t[:1])[0]) if len(imu) else t0_ns
        transforms = [T["geometry_msgs/msg/TransformStamped"](
            header=header(first, "world"), child_frame_id=f"bs{k}",
            transform=T["geometry_msgs/msg/Transform"](translation=Vec(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                                                       rotation=Quat(x=0.0, y=0.0, z=0.0, w=1.0)))
            for k, p in enumerate(deployment.p_WA)]
        writer.write(tf, first, store.serialize_cdr(T["tf2_msgs/msg/TFMessage"](transforms=transforms),
                                                     "tf2_msgs/msg/TFMessage"))
        conn = connection("/imu", "sensor_msgs/msg/Imu")
        rate = (len(imu) - 1) / float(imu.t[-1] - imu.t[0]) if len(imu) > 1 else 200.0
        profile = imu.profile
        gyro_var = 0.0 if profile is None else profile.gyroscope_noise_density ** 2 * rate
        accel_var = 0.0 if profile is None else profile.accelerometer_noise_density ** 2 * rate
        no_orientation = np.zeros(9)
        no_orientation[0] = -1.0  # REP 145: no orientation estimate
        gyro_cov, accel_cov = np.diag([gyro_var] * 3).ravel(), np.diag([accel_var] * 3).ravel()
        Imu = T["sensor_msgs/msg/Imu"]
        stamps = ns_stamps(t0_ns, imu.t).tolist()
        for ns, w, a in zip(stamps, imu.w_WB_B.tolist(), imu.aproper_WB_B.tolist(), strict=True):
            msg = Imu(header=header(ns, "imu"), orientation=Quat(x=0.0, y=0.0, z=0.0, w=1.0),
                      orientation_covariance=no_orientation, angular_velocity=Vec(x=w[0], y=w[1], z=w[2]),
                      angular_velocity_covariance=gyro_cov, linear_acceleration=Vec(x=a[0], y=a[1], z=a[2]),
                      linear_acceleration_covariance=accel_cov)
            writer.write(conn, ns, store.serialize_cdr(msg, "sensor_msgs/msg/Imu"))
        Pose, PoseStamped = T["geometry_msgs/msg/Pose"], T["geometry_msgs/msg/PoseStamped"]
        for topic, (t, p, q) in {"/ground_truth/pose": (truth_t, truth_p, truth_q),
                                 **{f"/{name}/pose": est for name, est in estimates.items()}}.items():
            conn = connection(topic, "geometry_msgs/msg/PoseStamped")
            rows = zip(ns_stamps(t0_ns, t).tolist(), np.asarray(p, float).tolist(), np.asarray(q, float).tolist(),
                       strict=True)
            for ns, pi, qi in rows:
                msg = PoseStamped(header=header(ns, "world"), pose=Pose(
                    position=Point(x=pi[0], y=pi[1], z=pi[2]), orientation=Quat(x=qi[1], y=qi[2], z=qi[3], w=qi[0])))
                writer.write(conn, ns, store.serialize_cdr(msg, "geometry_msgs/msg/PoseStamped"))
        conn = connection("/toa", "toa5g_msgs/msg/ToaRange")
        Toa = T["toa5g_msgs/msg/ToaRange"]
        for z, ns in zip(ranges, ns_stamps(t0_ns, np.array([z.t for z in ranges], float)).tolist(), strict=True):
            msg = Toa(header=header(ns, f"bs{z.bs_id}"), bs_id=z.bs_id, range=z.range, sigma=z.sigma,
                      quantization=z.quantization_m, kind=z.kind, ref_id=-1 if z.ref_id is None else z.ref_id,
                      sigma_ref=z.sigma_ref)
            writer.write(conn, ns, store.serialize_cdr(msg, "toa5g_msgs/msg/ToaRange"))
    return path


def _new_bag_path(path: Path) -> Path:
    """``path`` if nothing is there yet (rosbags writes a bag into a new folder), else FileExistsError."""
    if path.exists():
        raise FileExistsError(f"{path} exists; a bag is written into a new folder (remove it or pick another)")
    return path


def bag_summary(path: str | Path) -> dict[str, dict[str, Any]]:
    """Per topic of a rosbag2 folder: message type, count, first and last stamp [ns] (read back with rosbags)."""
    from rosbags.rosbag2 import Reader

    out: dict[str, dict[str, Any]] = {}
    with Reader(Path(path)) as reader:
        for conn in reader.connections:
            out[conn.topic] = {"type": conn.msgtype, "count": 0, "first_ns": None, "last_ns": None}
        for conn, ns, _ in reader.messages():
            row = out[conn.topic]
            row["count"] += 1
            row["first_ns"] = ns if row["first_ns"] is None else min(row["first_ns"], ns)
            row["last_ns"] = ns if row["last_ns"] is None else max(row["last_ns"], ns)
    return out


class EpisodeStreams:
    """What a closed-loop episode fed its estimator and what really happened, collected as it flies and written by
    ``export_run`` when it ends (``ToA5GHoverEnv(export_dir=...)``, ``toa5g hover/track --export-dir``)."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.imu: list[tuple[float, list[float], list[float]]] = []
        self.truth: list[tuple[float, np.ndarray, np.ndarray, np.ndarray]] = []
        self.ranges: list[RangeMeasurement] = []
        self.true_m: list[float] = []
        self.estimate: list[tuple[float, np.ndarray, np.ndarray]] = []
        self.initial: InitialState | None = None

    def write(self, deployment: Deployment, estimator: str, profile: ImuProfile, vibration_free: bool,
              bag: str | None = None) -> list[Path]:
        """The episode as an export folder (the clock's t = 0 at the episode start: t0_ns 0)."""
        t = np.array([x[0] for x in self.imu], float)
        imu = ImuData(t, np.array([x[1] for x in self.imu], float).reshape(-1, 3),
                      np.array([x[2] for x in self.imu], float).reshape(-1, 3), profile, vibration_free)
        truth_t = np.array([x[0] for x in self.truth], float)
        p, q, v = (np.array([x[k] for x in self.truth], float).reshape(-1, n) for k, n in ((1, 3), (2, 4), (3, 3)))
        est = (np.array([x[0] for x in self.estimate], float),
               np.array([x[1] for x in self.estimate], float).reshape(-1, 3),
               np.array([x[2] for x in self.estimate], float).reshape(-1, 4))
        return export_run(self.folder, imu=imu, truth_t=truth_t, truth_p=p, truth_q=q, truth_v=v, ranges=self.ranges,
                          true_range_m=np.array(self.true_m, float), deployment=deployment, t0_ns=0,
                          estimates={estimator: est}, bag=bag, initial=self.initial)
