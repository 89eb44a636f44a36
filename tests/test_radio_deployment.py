"""Deployments: files in and out, built-ins, validation, the numpy line-of-sight test, NLOS ranges."""

from __future__ import annotations

import math

import numpy as np
import pytest

from toa5g.radio import (
    PAPER_BS_POSITIONS,
    BsLayout,
    Deployment,
    DeploymentError,
    Obstacle,
    RangeModel,
    RangeSampler,
    UnknownNameError,
    get_deployment,
    simulate_ranges,
)

LAB = """
name = "lab"
scenario = "3gpp"
[room]
min = [-4.0, -4.0, 0.0]
max = [4.0, 4.0, 3.5]
[[bs]]
id = "north"
position = [0.0, 4.5, 3.0]
[[bs]]
id = "east"
position = [4.5, 0.0, 2.5]
[[bs]]
id = "south"
position = [0.0, -4.5, 2.8]
[[obstacle]]
kind = "box"              # also "cylinder" (center, radius, half_height)
center = [0.0, 3.0, 1.5]
half_size = [2.0, 0.1, 1.5]
penetration_loss_db = 20.0
[[obstacle]]
kind = "cylinder"
center = [2.0, -1.0, 1.5]
radius = 0.3
half_height = 1.5
material = "concrete"
"""


@pytest.fixture
def lab(tmp_path):
    path = tmp_path / "lab.toml"
    path.write_text(LAB)
    return path


def test_the_documented_lab_file_loads_and_round_trips_in_every_format(lab, tmp_path):
    d = Deployment.load(lab)
    assert d.name == "lab" and d.scenario == "3gpp" and [b.id for b in d.bs] == ["north", "east", "south"]
    assert d.obstacles[0].penetration_loss_db == 20.0
    assert d.obstacles[1].penetration_loss_db == pytest.approx(5 + 4 * 28.0)  # 38.901 concrete at 28 GHz
    for suffix in (".toml", ".yaml", ".json"):
        again = Deployment.load(d.save(tmp_path / f"again{suffix}"))
        assert again == d and again.content_hash == d.content_hash


def test_sixteen_base_stations_and_an_opaque_obstacle_round_trip(tmp_path):
    ring = [{"id": f"g{k}", "position": [5 * math.cos(k / 2.5), 5 * math.sin(k / 2.5), 3.0]} for k in range(16)]
    d = Deployment.from_dict({"name": "ring", "room": {"min": [-4, -4, 0], "max": [4, 4, 3]}, "bs": ring,
                              "obstacle": [{"kind": "box", "center": [0, 0, 1], "half_size": [0.5, 0.5, 1],
                                            "penetration_loss_db": "opaque"}]})
    assert len(d.bs) == 16 and math.isinf(d.obstacles[0].penetration_loss_db)
    assert Deployment.load(d.save(tmp_path / "ring.toml")) == d


def test_builtins_paper_is_the_papers_layout_and_factory_is_a_hall_with_nlos():
    assert np.array_equal(get_deployment("paper").p_WA, PAPER_BS_POSITIONS)
    for k in (2, 3, 4, 5):
        assert np.array_equal(get_deployment(f"paper:{k}").p_WA, BsLayout.paper(k).p_WA)
        assert get_deployment(f"paper:{k}").name == f"paper:{k}"
    factory = get_deployment("factory")
    assert factory.scenario == "industrial" and len(factory.bs) >= 8 and len(factory.obstacles) >= 4
    assert np.allclose(factory.room.half_size * 2, (20.0, 12.0, 6.0))
    aisle = np.column_stack([np.linspace(-6, 6, 50), np.zeros(50), np.full(50, 1.5)])
    nlos = np.mean(factory.loss_db(aisle) > 0)
    assert 0.3 < nlos < 0.8  # a good share of the links, not all of them
    assert get_deployment("factory:4").name == "factory:4" and len(get_deployment("factory:4").bs) == 4


def test_shorthands_override_the_deployment():
    d = get_deployment("paper").with_radio(scenario="3gpp", bs=3, model="gaussian", snr_db="link_budget")
    assert d.scenario == "3gpp" and len(d.bs) == 3 and d.radio.model == "gaussian" and d.radio.snr_db is None
    assert d.content_hash != get_deployment("paper:3").content_hash


@pytest.mark.parametrize(("edit", "message"), [
    (lambda t: t.replace("[room]\nmin = [-4.0, -4.0, 0.0]\nmax = [4.0, 4.0, 3.5]\n", ""), "missing key 'room'"),
    (lambda t: t.replace("max = [4.0, 4.0, 3.5]", "max = [4.0, -5.0, 3.5]"), "min < max on every axis"),
    (lambda t: t.replace("position = [0.0, 4.5, 3.0]", "position = [0.0, 3.0, 1.0]"),
     "bs\\[0\\] \\('north'\\) at \\[0.0, 3.0, 1.0\\] is inside obstacle\\[0\\]"),
    (lambda t: t.replace("position = [4.5, 0.0, 2.5]", "position = [4.5, nan, 2.5]"),
     "bs\\[1\\].position: expected 3 finite numbers"),
    (lambda t: t.replace('kind = "box" ', 'kind = "sphere" '), "obstacle\\[0\\].kind: 'sphere'; valid: box, cylinder"),
    (lambda t: t.replace('kind = "box" ', 'kind = "boxx" '), "Did you mean 'box'"),
    (lambda t: t.replace("half_size = [2.0, 0.1, 1.5]", "half_sise = [2.0, 0.1, 1.5]"),
     "obstacle\\[0\\]. 'half_sise'.*Did you mean 'half_size'"),
    (lambda t: t.replace('scenario = "3gpp"', 'senario = "3gpp"'), "unknown key .*'senario'.*Did you mean 'scenario'"),
    (lambda t: t.replace('scenario = "3gpp"', 'scenario = "5g"'), "unknown scenario '5g'"),
    (lambda t: t.replace("penetration_loss_db = 20.0", "penetration_loss_db = -3"),
     "penetration_loss_db: expected a number >= 0"),
    (lambda t: t.replace('id = "east"', 'id = "north"'), "'north' is used twice"),
    (lambda t: t.replace("radius = 0.3", "radius = 0"), "obstacle\\[1\\].radius: expected a number > 0"),
    (lambda t: t.replace("[[bs]]", "[[bs]]\n[bs.extra]\nfoo = 1", 1), "bs\\[0\\]. 'extra'"),
    (lambda t: t + "\n[radio]\ndetector = [\"paper\"]\n", "radio.detector: .*paper.*; valid: paper, refined"),
    (lambda t: t.replace('material = "concrete"', 'material = {a = 1}'), "obstacle\\[1\\].material: "),
    (lambda t: t.replace("position = [0.0, 4.5, 3.0]", "position = [0.0, 4.5e9, 3.0]"), "within ±10000"),
    (lambda t: t + "\n[radio]\nrate_hz = 1e-320\n", "radio.rate_hz: expected a rate in \\[0.01, 1000\\] Hz"),
    (lambda t: t + "\n[nlos]\nlg_delay_mu = 1e300\n", "nlos.lg_delay_mu: expected a number in \\[-12, -5\\]"),
    (lambda t: t + "\n[radio]\nmodel = \"quantised\"\n", "(?i)did you mean 'quantized'"),
    (lambda t: t.replace("[room]", "[room"), "not valid TOML"),
])
def test_bad_deployment_files_give_one_clear_line_naming_the_file_and_key(lab, edit, message):
    lab.write_text(edit(LAB))
    with pytest.raises((DeploymentError, UnknownNameError), match=message) as info:
        Deployment.load(lab)
    assert str(lab) in str(info.value) and "\n" not in str(info.value)


def test_unknown_names_and_files(tmp_path):
    with pytest.raises(UnknownNameError, match="Did you mean 'factory'"):
        get_deployment("fatcory")
    with pytest.raises(DeploymentError, match="no such deployment file"):
        get_deployment(tmp_path / "missing.toml")
    with pytest.raises(DeploymentError, match=r"2\.\.5 BS"):
        get_deployment("paper:7")
    (tmp_path / "list.json").write_text("[1, 2]")
    with pytest.raises(DeploymentError, match="expected a table of keys"):
        Deployment.load(tmp_path / "list.json")


def test_segment_obstacle_test_on_known_cases():
    box = Obstacle(kind="box", center=(0.0, 0.0, 1.0), half_size=(1.0, 1.0, 1.0))
    cyl = Obstacle(kind="cylinder", center=(0.0, 0.0, 1.0), radius=0.5, half_height=1.0)
    a = np.array([[-3.0, 0.0, 1.0], [-3.0, 2.0, 1.0], [0.0, 0.0, 3.0], [-3.0, 0.0, 2.5], [-0.2, 0.0, 1.0]])
    b = np.array([[3.0, 0.0, 1.0], [3.0, 2.0, 1.0], [0.0, 0.0, -1.0], [3.0, 0.0, 2.5], [0.2, 0.0, 1.0]])
    assert box.crossed(a, b).tolist() == [True, False, True, False, True]
    assert cyl.crossed(a, b).tolist() == [True, False, True, False, True]
    assert not cyl.crossed(np.array([-3.0, 0.6, 1.0]), np.array([3.0, 0.6, 1.0]))
    assert box.crossed(np.array([-3.0, 0.9, 1.0]), np.array([3.0, 0.9, 1.0]))


def _nlos_setup():
    d = get_deployment("factory")
    t = np.arange(0.0, 20.0, 0.2)
    p = np.column_stack([3.0 * np.sin(0.2 * t), 0.5 * np.cos(0.3 * t), np.full(len(t), 1.5)])
    return d, t, p


def test_obstructed_links_carry_a_positive_excess_and_the_flag():
    d, t, p = _nlos_setup()
    loss = d.loss_db(p)
    model = RangeModel(kind="quantized")
    z = simulate_ranges(t, p, d.layout, d.scenarios, model, np.random.default_rng(0), loss, d.nlos)
    true = np.linalg.norm(p[:, None, :] - d.p_WA[None], axis=2).ravel()
    err = np.array([m.range for m in z]) - true
    los = np.array([m.los for m in z])
    assert np.array_equal(los, (loss == 0).ravel())
    assert np.all(np.abs(err[los]) < 2.0) and np.median(err[~los]) > 2.0  # 38.901 §7.6.9: median 9.5 m
    clear = simulate_ranges(t, p, d.layout, d.scenarios, model, np.random.default_rng(0))
    assert [m.range for m, ok in zip(clear, los, strict=True) if ok] == [m.range for m in np.array(z)[los]]
    assert all(m.los is None for m in clear)


def test_nlos_excess_is_correlated_along_the_flight():
    d, t, p = _nlos_setup()
    loss = np.full((len(t), len(d.bs)), 30.0)  # every link blocked all along
    z = simulate_ranges(t, p, d.layout, d.scenarios, RangeModel(kind="gaussian"), np.random.default_rng(1), loss)
    err = (np.array([m.range for m in z]) - np.linalg.norm(p[:, None, :] - d.p_WA[None], axis=2).ravel()).reshape(
        len(t), -1)
    lag1 = [np.corrcoef(err[:-1, k], err[1:, k])[0, 1] for k in range(err.shape[1])]
    assert np.median(lag1) > 0.8  # the UE moves ~0.1 m per epoch against a 6 m decorrelation distance


def test_the_epoch_sampler_flags_and_biases_blocked_links_only():
    d, _, p = _nlos_setup()
    sampler = RangeSampler(d.layout, d.scenarios, RangeModel(), np.random.default_rng(2), d.nlos)
    loss = d.loss_db(p[0])[0]
    z = sampler.measure(0.0, p[0], loss)
    err = np.array([m.range for m in z]) - np.linalg.norm(p[0] - d.p_WA, axis=1)
    assert [m.los for m in z] == (loss == 0).tolist()
    assert np.all(np.abs(err[loss == 0]) < 2.0) and np.all(err[loss > 0] > 0)


def test_file_colon_k_shorthand_flush_mounted_bs_and_overrides_named_as_such(lab, tmp_path):
    assert [b.id for b in get_deployment(f"{lab}:2").bs] == ["north", "east"]
    mounted = LAB.replace("position = [0.0, 4.5, 3.0]", "position = [0.0, 3.1, 2.0]")  # on the wall's face
    (tmp_path / "mounted.toml").write_text(mounted)
    assert Deployment.load(tmp_path / "mounted.toml").bs[0].position == (0.0, 3.1, 2.0)
    with pytest.raises(DeploymentError, match=r"radio.rate_hz.*given as an override: rate_hz=0"):
        Deployment.load(lab).with_radio(rate_hz=0)
