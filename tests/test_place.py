"""``toa5g place``: base-station placement that minimizes the posterior position bound."""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest

from toa5g.cli import main
from toa5g.env import (
    PlacementFlight,
    candidate_positions,
    ceiling_grid,
    deployment_bound,
    nlos_range_sigma_m,
    place_base_stations,
    placement_flight,
)
from toa5g.radio import BaseStation, Deployment, get_deployment

SEQUENCE = "builtin:lissajous"


@pytest.fixture(scope="module")
def paper() -> Deployment:
    return get_deployment("paper")


@pytest.fixture(scope="module")
def flight() -> PlacementFlight:
    return placement_flight(SEQUENCE, duration_s=12.0, rate_hz=5.0)


@pytest.fixture(scope="module")
def candidates(paper: Deployment) -> np.ndarray:
    return ceiling_grid(paper.room, spacing_m=4.0)  # 3 × 3 on the ceiling + 8 on the walls


@pytest.fixture(scope="module")
def placed(paper: Deployment, candidates: np.ndarray, flight: PlacementFlight):
    return place_base_stations(paper, candidates, 5, flight, n_min=2)


def _with_bs(deployment: Deployment, positions: np.ndarray) -> Deployment:
    bs = tuple(BaseStation(id=f"C{k}", position=tuple(float(v) for v in p)) for k, p in enumerate(positions))
    return dataclasses.replace(deployment, name="subset", bs=bs)


def _write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def test_ceiling_grid_of_the_paper_room(paper: Deployment) -> None:
    grid = ceiling_grid(paper.room)
    assert grid.shape == (41, 3)
    ceiling = np.isclose(grid[:, 2], 3.3)
    assert ceiling.sum() == 25 and np.allclose(grid[~ceiling, 2], 1.75)
    assert np.all(paper.room.contains(grid))
    assert len(np.unique(grid, axis=0)) == len(grid)
    assert ceiling_grid(paper.room, walls=False).shape == (25, 3)
    points, label = candidate_positions("ceiling-grid:4", paper)
    assert points.shape == (17, 3) and "ceiling-grid" in label


def test_search_bound_equals_position_bound(placed) -> None:
    """The search's reduced recursion gives the same number as ``position_bound`` on the full flight."""
    for step in placed.steps:
        assert step.search_bound_m == pytest.approx(step.bound_m, rel=1e-9)
        assert step.positions.shape == (step.n, 3)


def test_chosen_beats_random_subsets_and_the_paper_layout(placed, paper, candidates, flight) -> None:
    rng = np.random.default_rng(7)
    for step in placed.steps:
        assert step.exhaustive  # 17 candidates: every subset of up to 5 is scored, the set is their optimum
        for _ in range(6):
            subset = candidates[rng.choice(len(candidates), step.n, replace=False)]
            assert step.bound_m <= deployment_bound(_with_bs(paper, subset), flight) + 1e-12
        if step.n <= len(paper.bs):
            assert step.baseline_m == pytest.approx(deployment_bound(paper, flight, step.n))
            assert step.bound_m < 0.9 * step.baseline_m  # the paper's BS are up to 40 m away outside the room
        else:
            assert step.baseline_m is None


@pytest.fixture(scope="module")
def searched(paper, candidates, flight):
    """The same placement by the beam search with swaps only (no exhaustive scoring)."""
    return place_base_stations(paper, candidates, 5, flight, n_min=2, exhaustive_sets=0)


def test_beam_search_is_near_the_optimum(searched, placed, paper, candidates, flight) -> None:
    rng = np.random.default_rng(11)
    for step in searched.steps:
        assert not step.exhaustive
        assert step.search_bound_m == pytest.approx(step.bound_m, rel=1e-9)
        optimum = placed.step(step.n).bound_m
        assert optimum * (1 - 1e-9) <= step.bound_m <= 1.05 * optimum
        for _ in range(6):
            subset = candidates[rng.choice(len(candidates), step.n, replace=False)]
            assert step.bound_m <= deployment_bound(_with_bs(paper, subset), flight) + 1e-12


def test_no_single_swap_improves_the_searched_set(searched, paper, candidates, flight) -> None:
    step = searched.step(3)
    others = [c for c in range(len(candidates)) if c not in step.indices]
    for i in range(step.n):
        for c in others[::2]:
            idx = list(step.indices)
            idx[i] = c
            assert deployment_bound(_with_bs(paper, candidates[idx]), flight) >= step.bound_m * (1 - 1e-9)


def test_bound_never_grows_with_n(placed, searched, paper, candidates, flight) -> None:
    assert [s.n for s in placed.steps] == [2, 3, 4, 5]
    greedy = place_base_stations(paper, candidates, 5, flight, n_min=1, swap=False, beam_width=1, exhaustive_sets=0)
    for result in (placed, searched, greedy):
        bounds = [s.bound_m for s in result.steps]
        assert all(b1 <= b0 * (1 + 1e-9) for b0, b1 in itertools.pairwise(bounds))
    for n in range(1, 5):  # plain greedy sets are nested: each adds one point to the last
        assert set(greedy.step(n).indices) < set(greedy.step(n + 1).indices)
    for step in searched.steps:  # the beam and the swaps only help
        assert step.bound_m <= greedy.step(step.n).bound_m * (1 + 1e-9)


def test_written_deployment_loads_back(placed, paper, tmp_path: Path) -> None:
    for suffix in (".toml", ".json", ".yaml"):
        path = placed.save(tmp_path / f"placed{suffix}")
        loaded = Deployment.load(path)
        assert len(loaded.bs) == 5 and [b.id for b in loaded.bs] == ["P1", "P2", "P3", "P4", "P5"]
        np.testing.assert_allclose(loaded.p_WA, placed.step(5).positions)
        assert loaded.room == paper.room and loaded.radio == paper.radio and loaded.scenario == paper.scenario
    five = Deployment.load(tmp_path / "placed.toml")  # P1..P5 in greedy order: good prefixes (paper:K style)
    singles = [deployment_bound(_with_bs(paper, five.p_WA[[k]]), placed.flight) for k in range(5)]
    assert int(np.argmin(singles)) == 0
    pairs = [deployment_bound(_with_bs(paper, five.p_WA[[0, k]]), placed.flight) for k in range(1, 5)]
    assert int(np.argmin(pairs)) == 0
    three = Deployment.load(placed.save(tmp_path / "three.toml", n=3))
    assert len(three.bs) == 3
    assert get_deployment(str(tmp_path / "placed.toml")).first(4).name == "placed-paper:4"
    assert deployment_bound(three, placed.flight) == pytest.approx(placed.step(3).bound_m, rel=1e-9)


def test_rate_override_reaches_the_written_deployment(paper, candidates) -> None:
    result = place_base_stations(paper, candidates[:8], 3, SEQUENCE, duration_s=6.0, rate_hz=10.0)
    assert result.flight.rate_hz == 10.0 and len(result.flight.t_epoch) == 61
    assert result.placed().radio.rate_hz == 10.0 and result.step().baseline_m < deployment_bound(
        paper, SEQUENCE, 3, duration_s=6.0)  # twice the ranges: a lower bound for the paper's layout too


def test_candidate_files(paper, flight, candidates, tmp_path: Path) -> None:
    csv = _write(tmp_path / "c.csv", "x,y,z\n# mounting points\n" + "\n".join(
        ",".join(f"{v:.6f}" for v in p) for p in candidates[:6]) + "\n\n")
    points, _ = candidate_positions(csv, paper)
    np.testing.assert_allclose(points, candidates[:6], atol=1e-6)
    blanks = _write(tmp_path / "c.txt", "\n".join(" ".join(str(v) for v in p) for p in candidates[:4]))
    assert candidate_positions(blanks, paper)[0].shape == (4, 3)
    as_deployment = _with_bs(paper, candidates[:7]).save(tmp_path / "cands.toml")
    result = place_base_stations(paper, as_deployment, 3, flight)
    assert len(result.candidates) == 7 and [s.n for s in result.steps] == [3]


@pytest.mark.parametrize(("text", "message"), [
    ("", "no candidate positions"),
    ("x,y,z\n# nothing here\n", "no candidate positions"),
    ("1,2,3\nnan,0,3\n", "line 2: non-finite"),
    ("1,2,3\n4,5\n", "line 2: expected 3 numbers"),
    ("1,2,3\nfoo,bar,baz\n", "line 2: expected 3 numbers"),
])
def test_bad_candidate_files(paper, flight, tmp_path: Path, text: str, message: str) -> None:
    path = _write(tmp_path / "bad.csv", text)
    with pytest.raises(ValueError, match=message):
        place_base_stations(paper, path, 3, flight)


def test_bad_inputs(paper, flight, candidates) -> None:
    with pytest.raises(ValueError, match=r"n_bs=5 but only 4 usable candidate positions"):
        place_base_stations(paper, candidates[:4], 5, flight)
    with pytest.raises(ValueError, match=r"only 3 usable .*1 repeated dropped"):
        place_base_stations(paper, np.vstack([candidates[:3], candidates[:1]]), 4, flight)
    with pytest.raises(ValueError, match="n_bs must be an integer >= 1"):
        place_base_stations(paper, candidates, 0, flight)
    with pytest.raises(ValueError, match="n_min"):
        place_base_stations(paper, candidates, 3, flight, n_min=4)
    with pytest.raises(ValueError, match="not finite"):
        place_base_stations(paper, np.array([[0.0, 0.0, 3.0], [np.nan, 1.0, 3.0]]), 1, flight)
    with pytest.raises(ValueError, match=r"an \(M, 3\) array"):
        place_base_stations(paper, np.zeros((4, 2)), 1, flight)
    with pytest.raises(ValueError, match="no candidate positions"):
        place_base_stations(paper, np.zeros((0, 3)), 1, flight)
    with pytest.raises(FileNotFoundError, match="no such file"):
        place_base_stations(paper, "missing-candidates.csv", 1, flight)
    with pytest.raises(ValueError, match="beam_width"):
        place_base_stations(paper, candidates, 3, flight, beam_width=0)
    with pytest.raises(ValueError, match="ToA epochs at 5 Hz"):
        place_base_stations(paper, candidates, 3, flight, rate_hz=10.0)
    with pytest.raises(ValueError, match="refine"):
        place_base_stations(paper, candidates, 3, flight, refine=0)
    with pytest.raises(ValueError, match="exhaustive_sets"):
        place_base_stations(paper, candidates, 3, flight, exhaustive_sets=-1)
    with pytest.raises(ValueError, match="ceiling-grid:SPACING"):
        place_base_stations(paper, "ceiling-grid:wide", 1, flight)


def test_obstacles_drop_candidates_and_make_links_nlos() -> None:
    factory = get_deployment("factory")
    aisle = placement_flight("builtin:factory-aisle", duration_s=10.0)
    inside_rack = [0.0, 3.2, 2.5]
    behind_racks = [[-6.0, 5.9, 3.0], [0.0, 5.9, 3.0], [6.0, 5.9, 3.0], [-6.0, -5.9, 3.0], [0.0, -5.9, 3.0]]
    clear = [[-4.0, 0.0, 5.8], [4.0, 0.0, 5.8], [-9.9, 0.0, 4.0], [9.9, 0.0, 4.0]]
    result = place_base_stations(factory, np.array([inside_rack, *behind_racks, *clear]), 4, aisle, n_min=1)
    assert result.dropped["inside obstacles"] == 1 and len(result.candidates) == 9
    assert result.nlos_sigma_m == pytest.approx(nlos_range_sigma_m(factory))
    assert 20.0 < result.nlos_sigma_m < 25.0  # hypot(σ_LOS, c·10^-7.5·exp((0.4 ln 10)²) = 22.1 m)
    first = result.step(1)
    assert first.nlos_fraction < 0.5 and list(first.positions[0]) in clear
    assert result.step(4).bound_m < deployment_bound(factory, aisle, 4)
    # dropping obstructed links can only lose information
    assert deployment_bound(factory, aisle, 6, nlos_sigma_m=math.inf) >= deployment_bound(factory, aisle, 6)
    dropped = place_base_stations(factory, np.array(behind_racks + clear), 2, aisle, nlos_sigma_m=math.inf)
    assert dropped.nlos_sigma_m == math.inf
    assert dropped.step(2).search_bound_m == pytest.approx(dropped.step(2).bound_m, rel=1e-9)


def test_cli_place(paper, candidates, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    csv = _write(tmp_path / "cands.csv", "\n".join(",".join(repr(float(v)) for v in p) for p in candidates))
    out = tmp_path / "placed.toml"
    assert main(["place", "--deployment", "paper", "--candidates", str(csv), "--bs", "6", "--sequence", SEQUENCE,
                 "--duration-s", "10", "--exhaustive-sets", "1000", "--beam-width", "4", "--out", str(out),
                 "--json", str(tmp_path / "placed.json")]) == 0
    text = capsys.readouterr().out
    assert "place: lissajous" in text and "paper:N bound" in text and f"wrote {out} (6 BS)" in text
    rows = [line.split() for line in text.splitlines() if line.strip()[:1].isdigit() and "bound" not in line]
    table = {int(r[0]): r for r in rows if len(r) >= 3 and not r[0].endswith(":")}
    assert sorted(table) == [3, 4, 5, 6]
    for n in (3, 4, 5):
        assert float(table[n][1]) < float(table[n][2])  # beats paper:n
    assert table[6][2] == "–"
    assert "all 680 sets" in text and "beam 4 + swaps of 3" in text  # C(17, 3) = 680 ≤ 1000 < C(17, 4)
    summary = json.loads((tmp_path / "placed.json").read_text())
    assert [s["n"] for s in summary["steps"]] == [3, 4, 5, 6] and summary["n_candidates"] == 17
    loaded = Deployment.load(out)
    assert len(loaded.bs) == 6 and loaded.bs[0].id == "P1"


def test_cli_place_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    empty = _write(tmp_path / "empty.csv", "")
    with pytest.raises(SystemExit) as exc:
        main(["place", "--candidates", str(empty), "--bs", "3", "--sequence", SEQUENCE, "--duration-s", "5"])
    assert exc.value.code == 2 and "no candidate positions" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["place", "--candidates", "ceiling-grid", "--bs", "50", "--sequence", SEQUENCE, "--duration-s", "5"])
    assert exc.value.code == 2 and "only 41 usable candidate positions" in capsys.readouterr().err
