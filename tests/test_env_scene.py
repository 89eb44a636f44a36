"""A deployment's MuJoCo scene: obstacles as geoms, line of sight by ray casting, and every entry point on it."""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

import mujoco
import numpy as np
import pytest

from toa5g.env import (
    HoverConfig,
    ReplayConfig,
    SceneLineOfSight,
    ToA5GHoverEnv,
    fly_hover,
    run_replay,
    scene_model,
)
from toa5g.env._scene import OBSTACLE_GROUP
from toa5g.radio import Deployment, get_deployment

LAB = {"name": "lab", "scenario": "3gpp", "room": {"min": [-4, -4, 0], "max": [4, 4, 3.5]},
       "bs": [{"id": "north", "position": [0, 4.5, 3]}, {"id": "east", "position": [4.5, 0, 2.5]},
              {"id": "south", "position": [0, -4.5, 2.8]}, {"id": "west", "position": [-4.5, 0.5, 2.0]}],
       "obstacle": [{"kind": "box", "center": [0, 3, 1.5], "half_size": [2, 0.1, 1.5], "penetration_loss_db": 20},
                    {"kind": "cylinder", "center": [2, -1, 1.5], "radius": 0.4, "half_height": 1.5,
                     "penetration_loss_db": "opaque"},
                    {"kind": "box", "center": [-3, 0, 1], "half_size": [0.3, 2, 1], "material": "wood"}]}


@pytest.fixture(scope="module")
def lab() -> Deployment:
    return Deployment.from_dict(LAB, "lab")


TOUCHING = {"name": "touching", "room": {"min": [-4, -4, 0], "max": [4, 4, 3]},
            "bs": [{"id": "a", "position": [0, 3.5, 1.5]}, {"id": "b", "position": [3.7, 0.2, 1.0]},
                   {"id": "c", "position": [-3.6, -3.0, 2.5]}],
            "obstacle": [*({"kind": "box", "center": [x, 0, 1.5], "half_size": [0.5, 0.5, 1.5],
                            "penetration_loss_db": 10} for x in (-1, 0, 1)),  # three boxes face to face
                         {"kind": "box", "center": [0, 2, 1.5], "half_size": [1, 0.5, 1.5], "penetration_loss_db": 7},
                         {"kind": "box", "center": [0.5, 2, 1.5], "half_size": [1, 0.5, 1.5],
                          "penetration_loss_db": 9},  # overlapping the one before
                         {"kind": "cylinder", "center": [0.2, 2, 1.5], "radius": 0.3, "half_height": 1,
                          "penetration_loss_db": 5}]}  # inside both


@pytest.mark.parametrize("name", ["lab", "factory", "touching"])
def test_ray_casting_in_mujoco_equals_the_numpy_segment_test(name, lab):
    d = {"lab": lab, "touching": Deployment.from_dict(TOUCHING, "touching")}.get(name) or get_deployment("factory")
    caster = SceneLineOfSight(scene_model(d), d)
    p = np.random.default_rng(0).uniform(d.room.min, d.room.max, (600, 3))
    mj, ref = caster.loss_db(p), d.loss_db(p)
    assert np.array_equal(mj, ref)
    assert 0.1 < np.mean(ref > 0) < 0.9 and (name != "lab" or np.isinf(ref).any())
    if name == "touching":  # straight through the three touching boxes, and through all three overlapping shapes
        assert caster.loss_db(np.array([-3.5, 0.2, 1.0]))[1] == 30.0
        assert caster.loss_db(np.array([0.2, -3.0, 1.5]))[0] == 10.0 + 7 + 9 + 5
    assert np.array_equal(caster.loss_db(p[3]), ref[3])  # one epoch at a time, as the env asks


def test_the_scene_holds_the_obstacles_markers_and_room_and_compiles_without_warnings():
    d = get_deployment("factory")
    m = scene_model(d)
    data = mujoco.MjData(m)
    mujoco.mj_step(m, data)
    assert all(w.number == 0 for w in data.warning)
    geoms = [m.geom(i) for i in range(m.ngeom) if m.geom_group[i] == OBSTACLE_GROUP]
    assert len(geoms) == len(d.obstacles)
    assert sum(m.site(i).name.startswith("bs_") for i in range(m.nsite)) >= len(d.bs)
    room = m.geom("room")
    assert np.allclose(room.size, d.room.half_size) and np.allclose(room.pos, d.room.center)


def test_the_vehicle_own_geoms_never_block_its_links(lab):
    caster = SceneLineOfSight(scene_model(lab), lab)
    assert np.all(caster.loss_db(np.array([0.0, 0.0, 0.0]))[[1, 2]] == 0)  # the quadrotor sits at the origin


def test_paper_deployment_replay_is_the_bs_shorthand_bit_for_bit():
    a = run_replay(ReplayConfig(duration_s=8, bs=4, scenario="3gpp")).summary
    b = run_replay(ReplayConfig(duration_s=8, deployment="paper:4", scenario="3gpp")).summary
    keep = lambda s: {k: v for k, v in s.items() if k not in ("wall_s", "timing", "los_s")}  # noqa: E731
    assert keep(a) == keep(b) and a["deployment"]["name"] == "paper:4" and a["nlos_fraction"] == 0.0


@pytest.mark.parametrize("radio", ["quantized", "gaussian", "signal"])
def test_factory_replay_reports_nlos_per_bs_and_split_range_errors(radio):
    s = run_replay(ReplayConfig(sequence="builtin:factory-aisle", deployment="factory", radio=radio,
                                duration_s=6 if radio == "signal" else 20)).summary
    assert s["deployment"]["name"] == "factory" and len(s["deployment"]["hash"]) == 12
    assert 0.2 < s["nlos_fraction"] < 0.9 and len(s["nlos_fraction_per_bs"]) == 10
    assert max(s["nlos_fraction_per_bs"]) == 1.0 and min(s["nlos_fraction_per_bs"]) == 0.0
    los, nlos = s["range_error"]["los"], s["range_error"]["nlos"]
    assert los["n"] + nlos["n"] == s["n_ranges"]
    assert nlos["rms_m"] > 3 * los["rms_m"]
    assert s["los_s"] < 0.5 * s["wall_s"]


def test_factory_replay_is_reproducible_and_the_flags_never_reach_an_estimator():
    config = ReplayConfig(sequence="builtin:factory-aisle", deployment="factory", duration_s=10, seed=3)
    a, b = run_replay(config), run_replay(config)
    assert a.summary["ate_m"] == b.summary["ate_m"] and np.array_equal(a.p_WB, b.p_WB)
    assert any(z.los is False for z in a.measurements)


def test_obstacles_are_solid_in_dynamic_flight(lab):
    env = ToA5GHoverEnv(estimator="truth", deployment=lab, target=(0.0, 2.3, 1.5), start_offset_m=0.0,
                        episode_s=15.0)
    env.reset(seed=0)
    behind_the_wall = np.array([0.0, 1.0, 0.0, 0.0], np.float32)  # setpoint 1 m past the wall at y = 2.9..3.1
    while True:
        *_, terminated, truncated, info = env.step(behind_the_wall)
        if terminated or truncated:
            break
    assert terminated and info["reason"] == "crashed" and info["truth"]["p_WB"][1] < 2.95


def test_env_ranges_carry_the_geometry_flags_and_the_room_is_the_deployments():
    d = get_deployment("factory")
    env = ToA5GHoverEnv(estimator="truth", deployment=d, target=(0.0, 0.0, 1.5), episode_s=2.0)
    env.reset(seed=1)
    flags = []
    for _ in range(40):
        *_, info = env.step(np.zeros(4, np.float32))
        if info["ranges"]["valid"].any():
            expected = d.loss_db(info["truth"]["p_WB"])[0] == 0
            flags.append(np.array_equal(info["ranges"]["los"][0], expected))
    assert flags and all(flags)
    assert env._room == (*d.room.min, *d.room.max)


def test_hover_and_track_results_name_the_deployment_and_its_nlos():
    r = fly_hover(HoverConfig(estimator="truth", deployment="factory", duration_s=3.0, target=(0.0, 0.0, 1.5)))
    assert r["deployment"]["name"] == "factory" and 0 < r["nlos_fraction"] < 1 and r["range_error"]["nlos"]["n"] > 0


def test_cli_deployment_flag_on_replay_hover_track(tmp_path):
    path = tmp_path / "lab.json"
    path.write_text(json.dumps(LAB))
    for command in (["replay", "--sequence", "builtin:hover", "--duration-s", "4"], ["hover", "--seconds", "2"],
                    ["track", "--reference", "builtin:hover", "--seconds", "2"]):
        out = tmp_path / "out.json"
        proc = subprocess.run([sys.executable, "-m", "toa5g.cli", *command, "--deployment", str(path),
                               "--estimator", "truth", "--json", str(out)], capture_output=True, text=True,
                              timeout=300)
        assert proc.returncode == 0, proc.stderr
        assert "lab" in proc.stdout
        assert json.loads(out.read_text())["deployment"]["name"] == "lab"
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 'x'\n[room]\nmin = [0, 0, 0]\nmax = [1, 1, 1]\n")
    proc = subprocess.run([sys.executable, "-m", "toa5g.cli", "replay", "--deployment", str(bad)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "missing key 'bs'" in proc.stderr and "Traceback" not in proc.stderr


def test_the_recording_shows_obstacles_and_colours_links(tmp_path, lab):
    from rerun.chunk import RrdReader

    path = tmp_path / "lab.rrd"
    run_replay(ReplayConfig(sequence="builtin:circle", deployment=lab, duration_s=6), record_path=path)
    entities = {c.entity_path for c in RrdReader(path).store().stream()}
    assert {"/world/obstacles/boxes", "/world/obstacles/cylinders", "/world/links"} <= entities


def test_base_stations_of_several_scenarios_each_get_their_own_grid_and_chain():
    d = Deployment.from_dict({**LAB, "obstacle": [], "bs": [{**b, "scenario": s} for b, s in
                                                          zip(LAB["bs"], ["industrial", "mmmagic", "3gpp", "mmmagic"],
                                                              strict=True)]}, "mixed")
    assert d.scenarios == ("industrial", "mmmagic", "3gpp", "mmmagic")
    r = run_replay(ReplayConfig(sequence="builtin:circle", deployment=d, duration_s=5))
    cells = {z.bs_id: z.quantization_m for z in r.measurements}
    assert cells[0] == pytest.approx(2.44, abs=0.01) and cells[1] == cells[3] == pytest.approx(0.61, abs=0.01)
    assert cells[2] == pytest.approx(1.22, abs=0.01)
    sig = run_replay(ReplayConfig(sequence="builtin:circle", deployment=d, radio="signal", duration_s=2))
    assert [z.bs_id for z in sig.measurements[:4]] == [0, 1, 2, 3]
    assert np.all(np.abs(np.array([z.range for z in sig.measurements]) - np.linalg.norm(
        np.array([z.p_WA for z in sig.measurements]) - sig.reference.p_WB[0], axis=1)) < 10.0)
    env = ToA5GHoverEnv(estimator="truth", deployment=d, radio="signal", episode_s=1.0)
    env.reset(seed=0)
    *_, info = env.step(np.zeros(4, np.float32))
    assert info["ranges"]["valid"].tolist() == [[True] * 4]


def test_a_trajectory_file_is_a_flight_for_replay_and_track(tmp_path):
    from toa5g.env import builtin_motion, save_tum

    k = builtin_motion("circle", 12.0).sample(100.0)
    path = tmp_path / "my_flight.txt"
    save_tum(path, k.t, k.p_WB, k.q_WB)
    s = run_replay(ReplayConfig(sequence=str(path), duration_s=8)).summary
    assert s["sequence"] == "my_flight" and s["ate_m"] < 1.0
    with pytest.raises(ValueError, match="imu='real' needs a EuRoC sequence folder"):
        ReplayConfig(sequence=str(path), imu="real")
    from toa5g.env import TrackConfig, fly_track

    r = fly_track(TrackConfig(reference=str(path), estimator="truth", duration_s=4.0))
    assert not r["terminated"] and r["rms_pos_err_m"] < 0.5 and r["reference"] == str(path)


def test_gym_make_takes_a_deployment_and_passes_the_env_checker():
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    import toa5g  # noqa: F401  (registers the ids)

    env = gym.make("ToA5GTrack-v0", deployment="factory", reference="builtin:factory-aisle", estimator="truth",
                   episode_s=2.0)
    check_env(env.unwrapped, skip_render_check=True)
    assert env.unwrapped.deployment.name == "factory"
    env.close()


def test_renders_show_the_obstacles():
    import dataclasses

    site = get_deployment("factory")
    images = []
    for d in (site, dataclasses.replace(site, obstacles=())):
        env = ToA5GHoverEnv(estimator="truth", deployment=d, render_mode="rgb_array", target=(0.0, 0.0, 1.5))
        env.reset(seed=0)
        try:
            images.append(env.render().astype(float))
        except mujoco.FatalError as exc:  # as test_env_gym's render test: CI sets MUJOCO_GL=egl
            pytest.skip(f"no GL for offscreen rendering: {exc}")
        env.close()
    changed = np.mean(np.abs(images[0] - images[1]).sum(axis=2) > 30)
    assert changed > 0.2  # the racks and pillars fill a good part of the default view


@pytest.mark.parametrize("name", ["eskf", "graph", "ekf", "multilat"])
def test_estimators_never_read_the_line_of_sight_flags(name):
    import dataclasses

    from toa5g.env import load_motion, run_estimator, simulate_replay_ranges, synthesize_imu
    from toa5g.estimators import InitialState, make_estimator

    config = ReplayConfig(sequence="builtin:factory-aisle", deployment="factory", duration_s=6)
    motion, reference, real_imu, _ = load_motion(config)
    imu, truth = synthesize_imu(config, motion, real_imu, np.random.default_rng(0))
    ranges, _, _ = simulate_replay_ranges(config, motion, imu.t[0], imu.t[-1], reference.t0_ns,
                                          np.random.default_rng(1))
    flipped = [dataclasses.replace(z, los=None if z.los else True) for z in ranges]
    runs = []
    for stream in (ranges, flipped):
        initial = InitialState(t=float(imu.t[0]), p_WB=truth.p_WB[0], q_WB=truth.q_WB[0], v_WB=truth.v_WB[0])
        runs.append(run_estimator(make_estimator(name, initial), imu, truth, stream))
    assert np.array_equal(runs[0].p_WB, runs[1].p_WB) and np.array_equal(runs[0].q_WB, runs[1].q_WB)


def test_the_hover_target_must_be_in_free_space_of_the_site(lab):
    with pytest.raises(ValueError, match="inside obstacle"):
        ToA5GHoverEnv(deployment=lab, target=(0.0, 3.0, 1.5))
    with pytest.raises(ValueError, match="inside the flight volume of deployment lab"):
        ToA5GHoverEnv(deployment=lab, target=(0.0, 0.0, 5.0))
    far = Deployment.from_dict({**LAB, "name": "far", "room": {"min": [10, 10, 0], "max": [20, 20, 4]}, "obstacle": [],
                                "bs": [{"id": "a", "position": [9, 9, 3]}, {"id": "b", "position": [21, 15, 3]}]})
    from toa5g.env import ToA5GTrackEnv, builtin_motion, save_tum

    k = builtin_motion("circle", 8.0).sample(100.0)
    path = Path(tempfile.mkdtemp()) / "far.txt"
    save_tum(path, k.t, k.p_WB + np.array([15.0, 15.0, 0.0]), k.q_WB)
    env = ToA5GTrackEnv(reference=str(path), deployment=far, estimator="truth", episode_s=1.0)  # no hover target
    env.reset(seed=0)
    assert not env.step(np.zeros(4, np.float32))[2]
