"""EuRoC / TUM loaders on the real data, and malformed files named by file and line."""

from __future__ import annotations

import gzip

import numpy as np
import pytest

from toa5g.env import DatasetError, SplineMotion, Trajectory, builtin_motion, load_euroc, load_tum, save_tum

ASL_HEADER = "#timestamp, p_x, p_y, p_z, q_w, q_x, q_y, q_z, v_x, v_y, v_z, bw_x, bw_y, bw_z, ba_x, ba_y, ba_z\n"


def _asl_rows(n=40, t0=1403715888379057920):
    return [f"{t0 + k * 5_000_000},{0.01 * k},2.0,1.0,1.0,0.0,0.0,0.0,0.1,0,0,0,0,0,0,0,0\n" for k in range(n)]


def _write_sequence(tmp_path, rows, gz=False):
    folder = tmp_path / "SEQ" / "mav0" / "state_groundtruth_estimate0"
    folder.mkdir(parents=True)
    text = ASL_HEADER + "".join(rows)
    if gz:
        with gzip.open(folder / "data.csv.gz", "wt") as f:
            f.write(text)
    else:
        (folder / "data.csv").write_text(text)
    return tmp_path / "SEQ"


def test_real_sequences_load_and_crop_the_imu(sequences):
    lengths = {"V1_01_easy": 58.6, "V1_03_difficult": 79.0, "V2_02_medium": 83.2}
    for name, (folder, gt) in sequences.items():
        seq = load_euroc(folder, gt)
        assert seq.name == name
        assert seq.ground_truth.path_length_m == pytest.approx(lengths[name], abs=0.2)
        assert seq.imu.t[0] >= 0.0 and seq.imu.t[-1] <= seq.ground_truth.t[-1] + 1e-9
        assert np.median(np.diff(seq.imu.t)) == pytest.approx(0.005, abs=1e-6)
        assert seq.imu_profile.gyroscope_noise_density == pytest.approx(1.6968e-4)


def test_spline_velocity_matches_euroc_ground_truth_velocity(sequences):
    seq = load_euroc(*sequences["V1_03_difficult"])
    kin = SplineMotion(seq.ground_truth).evaluate(seq.ground_truth.t)
    rms = np.sqrt(np.mean((kin.v_WB - seq.ground_truth.v_WB) ** 2, axis=0))
    assert np.all(rms < 0.004)  # m/s
    assert np.abs(kin.p_WB - seq.ground_truth.p_WB).max() < 1e-3


def test_a_folder_without_the_asl_ground_truth_finds_its_tum_file(sequences):
    folder, tum = sequences["V1_01_easy"]
    seq = load_euroc(folder)  # this copy has only groundtruth_tum/V1_01_easy_original.txt
    assert seq.ground_truth_file == tum and seq.ground_truth_source == "TUM"
    with pytest.raises(DatasetError, match="does not exist"):
        load_euroc(folder / "nope")


@pytest.mark.parametrize("gz", [False, True])
def test_synthetic_asl_file_loads(tmp_path, gz):
    seq = load_euroc(_write_sequence(tmp_path, _asl_rows(), gz=gz))
    assert seq.imu is None and len(seq.ground_truth) == 40
    assert seq.ground_truth.t[1] == pytest.approx(0.005)


def test_a_sequence_is_fitted_once_per_process_until_its_files_change(tmp_path):
    """load_motion reuses the loaded sequence and its spline (read-only arrays); an edited file reloads."""
    from toa5g.env import ReplayConfig
    from toa5g.env._replay import load_motion

    folder = _write_sequence(tmp_path, _asl_rows(200))
    config = ReplayConfig(sequence=str(folder))
    first = load_motion(config)
    again = load_motion(ReplayConfig(sequence=str(folder)))
    assert again[0] is first[0] and again[1] is first[1]
    with pytest.raises(ValueError, match="read-only"):
        first[1].p_WB[0, 0] = 5.0
    data = folder / "mav0" / "state_groundtruth_estimate0" / "data.csv"
    data.write_text(data.read_text().replace(",2.0,1.0,", ",2.25,1.0,"))  # y moves (and the size changes: a
    changed = load_motion(config)  # rewrite within the clock's tick may keep the mtime)
    assert changed[1] is not first[1] and changed[1].p_WB[0, 1] == pytest.approx(2.25)
    assert load_motion(ReplayConfig(sequence=str(folder), duration_s=0.5))[1].t[-1] <= 0.5  # its own entry


@pytest.mark.parametrize(("mutate", "pattern"), [
    (lambda r: [*r[:2], "1403715888389057920,0.1,2.0\n", *r[3:]], r"data.csv:4: .*needs 17 columns, found 3"),
    (lambda r: [*r[:3], r[3].replace("2.0", "nan", 1), *r[4:]], r"data.csv:5: .*NaN"),
    (lambda r: [r[0], r[2], r[1], *r[3:]], r"data.csv:4: .*increase strictly"),
    (lambda r: [x.replace(",1.0,0.0,0.0,0.0,", ",2.0,0.0,0.0,0.0,") for x in r], r"data.csv:2: quaternion .*norm 2"),
    (lambda r: [x.replace(",2.0,1.0,", ",2000.0,1.0,") for x in r], r"data.csv:2: .*millimetres"),
    (lambda r: [], r"0 data rows"),
    (lambda r: [f"{1403715888.379 + 0.005 * k:.3f}" + x[x.index(","):] for k, x in enumerate(r)], r"Wrong unit"),
])
def test_malformed_files_name_file_line_and_problem(tmp_path, mutate, pattern):
    folder = _write_sequence(tmp_path, mutate(_asl_rows()))
    with pytest.raises(DatasetError, match=pattern):
        load_euroc(folder)


def test_tum_roundtrip(tmp_path):
    traj = builtin_motion("circle", 5.0).sample(50.0)
    path = tmp_path / "traj.txt"
    save_tum(path, traj.t, traj.p_WB, traj.q_WB, t0_ns=1_400_000_000_000_000_000)
    back = load_tum(path)
    assert back.t0_ns == 1_400_000_000_000_000_000
    assert np.allclose(back.t, traj.t, atol=1e-6) and np.allclose(back.p_WB, traj.p_WB, atol=1e-8)
    assert np.allclose(back.q_WB, traj.q_WB, atol=1e-8)
    (tmp_path / "bad.txt").write_text("0.0 1 2 3 0 0 0 1\n0.1 1 2 3 0 0 0\n")
    with pytest.raises(DatasetError, match=r"bad.txt:2: .*8 columns"):
        load_tum(tmp_path / "bad.txt")


def test_trajectory_validation():
    with pytest.raises(ValueError, match="increase strictly"):
        Trajectory(np.array([0.0, 0.0]), np.zeros((2, 3)), np.tile([1.0, 0, 0, 0], (2, 1)))
    with pytest.raises(ValueError, match="shape"):
        Trajectory(np.array([0.0, 1.0]), np.zeros((3, 3)), np.tile([1.0, 0, 0, 0], (2, 1)))


@pytest.mark.parametrize("name", ["hover", "circle", "figure8", "lissajous"])
def test_builtin_motions_stay_in_the_room_at_euroc_speeds(name):
    kin = builtin_motion(name).evaluate(np.arange(0.0, 30.0, 0.01))
    assert np.all(np.abs(kin.p_WB[:, :2]) <= 4.0) and np.all((kin.p_WB[:, 2] > 0.3) & (kin.p_WB[:, 2] < 3.0))
    speed = np.linalg.norm(kin.v_WB, axis=1)
    assert speed.max() < 2.0
    assert np.all(np.isfinite(kin.alpha_WB_B)) and np.abs(kin.alpha_WB_B).max() < 5.0
    with pytest.raises(KeyError, match="Did you mean 'circle'"):
        builtin_motion("circel")


def test_vicon2gt_ground_truth_loads_and_its_attitude_matches_gravity(euroc_dir):
    from toa5g.estimators import quat_to_rot_single

    folder = euroc_dir / "V1_01_easy"
    seq = {name: load_euroc(folder, ground_truth=folder / path) for name, path in (
        ("vicon2gt", "openvins_vicon2gt/V1_01_easy.csv"), ("tum", "groundtruth_tum/V1_01_easy_original.txt"))}
    gt = seq["vicon2gt"].ground_truth
    assert np.median(np.diff(gt.t)) == pytest.approx(0.05, abs=1e-3) and gt.v_WB is not None  # 20 Hz, full state
    angles = {}
    for name, s in seq.items():  # the vehicle rests at the start: the accelerometer measures -g in B
        first = np.searchsorted(s.imu.t, s.ground_truth.t[0])
        f_B = s.imu.aproper_WB_B[first:first + 100].mean(axis=0)
        g_B = quat_to_rot_single(s.ground_truth.q_WB[0]).T @ np.array([0.0, 0.0, 9.81])
        angles[name] = np.degrees(np.arccos(f_B @ g_B / np.linalg.norm(f_B) / 9.81))
    assert angles["vicon2gt"] < 1.0 < 2.0 < angles["tum"]  # measured 0.4-0.8 vs 2.7 deg


def test_one_resolver_finds_the_ground_truth_and_says_where(tmp_path, monkeypatch, sequences):
    """ASL csv, then groundtruth_tum/, then openvins_vicon2gt/; a relative --ground-truth is looked for in the working
    directory, then in the sequence folder; a parent folder, a file or an empty folder each get their own message."""
    from toa5g.env import find_ground_truth
    from toa5g.sweep import ground_truth_override

    folder = _write_sequence(tmp_path, _asl_rows())
    asl = folder / "mav0" / "state_groundtruth_estimate0" / "data.csv"
    (folder / "openvins_vicon2gt").mkdir()
    (folder / "openvins_vicon2gt" / "SEQ.csv").write_text(asl.read_text())
    assert find_ground_truth(folder) == (asl, "ASL csv") and ground_truth_override(folder) is None
    (folder / "groundtruth_tum").mkdir()
    gt = load_euroc(folder).ground_truth
    save_tum(folder / "groundtruth_tum" / "other_name.txt", gt.t, gt.p_WB, gt.q_WB)
    asl.rename(tmp_path / "moved.csv")
    assert find_ground_truth(folder) == (folder / "groundtruth_tum" / "other_name.txt", "TUM")  # the only one there
    seq = load_euroc(folder)
    assert seq.ground_truth_source == "TUM" and len(seq.ground_truth) == 40
    (folder / "groundtruth_tum" / "other_name.txt").unlink()
    assert find_ground_truth(folder) == (folder / "openvins_vicon2gt" / "SEQ.csv", "vicon2gt")
    monkeypatch.chdir(tmp_path)
    assert load_euroc(folder, "moved.csv").ground_truth_file == tmp_path / "moved.csv"  # the working directory
    assert load_euroc(folder, "openvins_vicon2gt/SEQ.csv").ground_truth_source == "given"  # then the folder
    with pytest.raises(DatasetError, match=r"not found in the working directory .* nor in the sequence folder"):
        load_euroc(folder, "nothere.csv")
    (folder / "openvins_vicon2gt" / "SEQ.csv").unlink()
    with pytest.raises(DatasetError, match=r"no ground truth found \(looked for mav0/state_groundtruth"):
        load_euroc(folder)
    with pytest.raises(DatasetError, match=r"no mav0/ here.*did you mean one of SEQ \(--sequence "):
        load_euroc(tmp_path)
    with pytest.raises(DatasetError, match="is a file, not a EuRoC sequence folder"):
        load_euroc(tmp_path / "moved.csv")
    # the real data: V1_01's copy has only its TUM file, which the sweep's rows score against as before
    v101, tum = sequences["V1_01_easy"]
    assert find_ground_truth(v101) == (tum, "TUM") and ground_truth_override(v101) == str(tum)
    assert ground_truth_override(sequences["V1_03_difficult"][0]) is None
