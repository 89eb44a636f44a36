"""Export a run for other tools and replay it back from the files (``--radio file``)."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from toa5g.cli import main
from toa5g.env import DatasetError, ReplayConfig, load_tum, run_replay
from toa5g.env._export import load_toa


def test_a_euroc_replay_exported_and_replayed_from_its_files_gives_the_same_result(sequences, tmp_path):
    folder, gt = sequences["V1_01_easy"]
    out = tmp_path / "V1_01_export"
    first = run_replay(ReplayConfig(sequence=str(folder), ground_truth=str(gt), imu="real", duration_s=25.0),
                       export=out)
    again = run_replay(ReplayConfig(sequence=str(out), imu="real", radio="file"))
    a, b = first.summary, again.summary
    assert b["radio"] == "file" and b["n_ranges"] == a["n_ranges"] and b["deployment"] == a["deployment"]
    # the same streams: the same estimate (the TUM ground truth's float-second stamps round to whole ns)
    assert b["ate_m"] == pytest.approx(a["ate_m"], abs=1e-9) and b["ate_smoothed_m"] == pytest.approx(
        a["ate_smoothed_m"], abs=1e-9)
    assert np.allclose(again.p_WB, first.p_WB, atol=1e-9)
    assert b["ground_truth"]["source"] == "ASL csv"
    ranges, deployment = load_toa(out, 0)
    assert len(ranges) == a["n_ranges"] and len(deployment.bs) == 5
    truth = load_tum(out / "tum" / "truth.txt")
    estimate = load_tum(out / "tum" / "eskf.txt")
    assert len(estimate) == len(first.t) and len(load_tum(out / "tum" / "eskf_smoothed.txt")) > 0
    i = np.searchsorted(truth.t, estimate.t[len(estimate) // 2])
    assert np.allclose(truth.p_WB[i], first.reference.p_WB[i], atol=1e-9)
    with open(out / "ranges.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == a["n_ranges"] and rows[0]["bs"] == "BS1"
    err = np.array([float(r["error_m"]) for r in rows])
    assert np.sqrt(np.mean(err ** 2)) == pytest.approx(a["range_error"]["rms_m"], rel=1e-9)


def test_signal_ranges_keep_their_diagnostics_and_los_flags_through_the_files(tmp_path):
    out = tmp_path / "signal"
    first = run_replay(ReplayConfig(sequence="builtin:circle", deployment="factory", radio="signal", duration_s=3.0),
                       export=out)
    ranges, _ = load_toa(out, first.reference.t0_ns)
    assert [z.diagnostics for z in ranges] == [z.diagnostics for z in first.measurements]
    assert [z.los for z in ranges] == [z.los for z in first.measurements]
    assert [z.t for z in ranges] == [z.t for z in first.measurements]  # the full-precision time column
    again = run_replay(ReplayConfig(sequence=str(out), imu="real", radio="file"))
    # the built-in circle comes back as a spline through its exported samples: close, not the same numbers
    assert again.summary["ate_m"] == pytest.approx(first.summary["ate_m"], rel=0.01)


def test_recorded_ranges_refuse_what_does_not_fit(tmp_path, capsys):
    out = tmp_path / "run"
    main(["export", "--duration-s", "3", "--out", str(out), "--no-progress"])
    assert "ATE" in capsys.readouterr().out
    sweep = tmp_path / "sweep"
    assert main(["sweep", "--sequences", str(out), "--imu", "real", "--radio", "file", "--estimators", "eskf",
                 "--out", str(sweep), "--backend", "serial", "--no-report", "--no-progress"]) == 0
    from toa5g._store import read_records

    (record,) = read_records(sweep / "records.jsonl")  # one run: the recorded deployment's scenario and BS count
    assert main(["sweep", "--sequences", str(out), "--imu", "real", "--radio", "file", "--estimators", "eskf",
                 "--out", str(tmp_path / "sweep2"), "--backend", "serial", "--no-report", "--no-progress",
                 "--export-dir", str(tmp_path / "exports"), "--rrd-dir", str(tmp_path / "rrd")]) == 0
    assert (tmp_path / "exports" / record["run_id"] / "mav0" / "toa0" / "data.csv").is_file()  # each run exported
    assert (tmp_path / "rrd" / f"{record['run_id']}.rrd").stat().st_size > 0  # ... and recorded
    assert record["spec"]["radio"] == "file" and record["summary"]["ate_m"] == pytest.approx(
        run_replay(ReplayConfig(sequence=str(out), imu="real", radio="file")).summary["ate_m"], abs=0)
    with pytest.raises(DatasetError, match=r"radio='file' needs ranges recorded with the sequence"):
        ReplayConfig(sequence=str(tmp_path), radio="file")
    with pytest.raises(ValueError, match="drop scenario"):
        ReplayConfig(sequence=str(out), radio="file", scenario="3gpp")
    data = out / "mav0" / "toa0" / "data.csv"
    lines = data.read_text().splitlines()
    fields = lines[3].split(",")
    fields[1] = "7"
    data.write_text("\n".join([*lines[:3], ",".join(fields), *lines[4:]]) + "\n")
    with pytest.raises(DatasetError, match=r"data.csv:4: bs_id 7 is not a BS of .*sensor.yaml \(0..4\)"):
        run_replay(ReplayConfig(sequence=str(out), imu="real", radio="file"))
    assert lines[2].split(",")[5] == "toa"  # each row says what it is
    fields = lines[2].split(",")
    fields[5] = "pseudo"  # not a measurement kind
    data.write_text("\n".join([*lines[:2], ",".join(fields), *lines[3:]]) + "\n")
    with pytest.raises(DatasetError, match=r"data.csv:3: toa0 ranges column 6 must be one of toa, pseudorange, tdoa, "
                                           r"rtt, got 'pseudo'"):
        load_toa(out, 0)
    data.write_text("\n".join([lines[0], *(",".join(x.split(",")[:5]) for x in lines[1:])]) + "\n")
    five, _ = load_toa(out, 0)  # the five ASL-like columns alone: kind toa, times from the ns stamps
    assert len(five) == len(lines) - 1 and five[0].t == 0.0
    for argv, message in ((["hover", "--radio", "file"], "--radio file replays recorded ranges; hover flies"),
                          (["replay", "--sequence", str(out), "--imu", "real", "--radio", "file", "--bs", "3"],
                           "--bs does not apply to --radio file")):
        with pytest.raises(SystemExit):
            main(argv)
        assert message in capsys.readouterr().err


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_the_ros2_bag_reads_back_with_every_stream(tmp_path, storage):
    pytest.importorskip("rosbags", reason='the ROS 2 bag export is an optional extra: pip install "toa5g[ros]"')
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from toa5g.env._export import TOA_RANGE_MSG, bag_summary

    out = tmp_path / "run"
    result = run_replay(ReplayConfig(duration_s=4.0), export=out, bag=storage)
    topics = bag_summary(out / "bag")
    n_imu = len((out / "mav0" / "imu0" / "data.csv").read_text().splitlines()) - 1
    assert {k: v["count"] for k, v in topics.items()} == {
        "/tf_static": 1, "/imu": n_imu, "/ground_truth/pose": len(result.reference.t),
        "/eskf/pose": len(result.t), "/eskf_smoothed/pose": len(result.smoothed[0]),
        "/toa": result.summary["n_ranges"]}
    assert topics["/toa"]["type"] == "toa5g_msgs/msg/ToaRange" and topics["/imu"]["type"] == "sensor_msgs/msg/Imu"
    store = get_typestore(Stores.ROS2_HUMBLE)
    store.register(get_types_from_msg(TOA_RANGE_MSG, "toa5g_msgs/msg/ToaRange"))
    with Reader(out / "bag") as reader:
        toa = [c for c in reader.connections if c.topic == "/toa"]
        first = next(reader.messages(connections=toa))
        msg = store.deserialize_cdr(first[2], "toa5g_msgs/msg/ToaRange")
        tf = store.deserialize_cdr(next(reader.messages(connections=[
            c for c in reader.connections if c.topic == "/tf_static"]))[2], "tf2_msgs/msg/TFMessage")
    z = result.measurements[0]
    assert (msg.bs_id, msg.range, msg.sigma, msg.header.frame_id) == (z.bs_id, z.range, z.sigma, f"bs{z.bs_id}")
    assert [t.child_frame_id for t in tf.transforms] == [f"bs{k}" for k in range(5)]
    assert tf.transforms[2].transform.translation.x == pytest.approx(result.measurements[2].p_WA[0])
    with pytest.raises(FileExistsError, match="exists"):
        run_replay(ReplayConfig(duration_s=1.0), export=out, bag=storage)
    with pytest.raises(ValueError, match="pass export= too"):
        run_replay(ReplayConfig(duration_s=1.0), bag=storage)


def test_evo_reads_the_exported_tum_files_and_agrees_on_the_ate(sequences, tmp_path):
    """What `evo_ape tum tum/truth.txt tum/eskf.txt` computes (no alignment), through evo's own file reader."""
    pytest.importorskip("evo", reason="evo is an optional test dependency (pip install -e .[test])")
    from evo.core import metrics, sync
    from evo.tools import file_interface

    folder, _ = sequences["V1_03_difficult"]
    result = run_replay(ReplayConfig(sequence=str(folder), imu="real", duration_s=20.0), export=tmp_path / "run")
    ref = file_interface.read_tum_trajectory_file(str(tmp_path / "run" / "tum" / "truth.txt"))
    for name, ours in (("eskf", result.summary["ate_m"]), ("eskf_smoothed", result.summary["ate_smoothed_m"])):
        est = file_interface.read_tum_trajectory_file(str(tmp_path / "run" / "tum" / f"{name}.txt"))
        ref_s, est_s = sync.associate_trajectories(ref, est, max_diff=0.001)
        ape = metrics.APE(metrics.PoseRelation.translation_part)
        ape.process_data((ref_s, est_s))
        assert ape.get_statistic(metrics.StatisticsType.rmse) == pytest.approx(ours, abs=1e-6), name


def test_a_hover_flight_exports_its_streams_and_replays_from_them(tmp_path, monkeypatch):
    from toa5g.env import HoverConfig, fly_hover
    from toa5g.env._export import EpisodeStreams, load_initial_state

    kept = {}
    write = EpisodeStreams.write

    def keep(self, *args, **kwargs):  # the flight's own estimates and truth, at full precision
        kept["estimate"], kept["truth"] = list(self.estimate), list(self.truth)
        return write(self, *args, **kwargs)

    monkeypatch.setattr(EpisodeStreams, "write", keep)
    out = tmp_path / "hover"
    flight = fly_hover(HoverConfig(duration_s=6.0), export_dir=out)
    loop = load_tum(out / "tum" / "eskf.txt")  # the estimate the controller flew on, at every step
    assert len(loop) == 600 and (out / "mav0" / "imu0" / "sensor.yaml").is_file()
    ranges, deployment = load_toa(out, 0)
    assert len(ranges) == 5 * 30 and deployment.name == "paper:5"  # epochs at 0, 0.2, ..., 5.8 s
    initial = load_initial_state(out, 0)
    assert initial.t == 0.0 and np.array_equal(initial.p_WB, kept["truth"][0][1])  # the spawn state
    replayed = run_replay(ReplayConfig(sequence=str(out), imu="real", radio="file"))
    assert replayed.summary["initial_state"] == "recorded"
    # the same samples at the same times, the same ranges and initial state: at each step of the flight (its estimate
    # after the IMU sample 1 ms before the step's end) the replayed estimate is the flight's, bit for bit
    t_loop = np.array([e[0] for e in kept["estimate"]])
    p_loop = np.array([e[1] for e in kept["estimate"]])
    i = np.searchsorted(replayed.t, t_loop - 0.001 - 1e-7)
    assert np.allclose(replayed.t[i], t_loop - 0.001, atol=1e-12, rtol=0)
    assert np.array_equal(replayed.p_WB[i], p_loop)
    truth = np.array([x[1] for x in kept["truth"]])[np.searchsorted([x[0] for x in kept["truth"]], t_loop - 1e-7)]
    assert np.sqrt(np.mean(np.sum((replayed.p_WB[i] - truth) ** 2, axis=1))) == flight["ate_m"]
    assert np.abs(loop.p_WB - p_loop).max() < 1e-9  # the TUM file keeps 9 decimals
