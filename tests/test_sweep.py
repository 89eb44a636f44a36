"""Sweeps: grid expansion, the crash-safe results store, kill-and-resume, failures, backends, the CLI."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from toa5g._store import ResultsStore, ResultsStoreError, load_arrays, read_records
from toa5g.cli import main
from toa5g.radio import UnknownNameError
from toa5g.report import build_rows, comparison, paper_results, write_report
from toa5g.sweep import PAPER_SEQUENCES, RunSpec, SweepError, SweepGrid, comparable, run_sweep

TINY = dict(sequences=("builtin:lissajous", "builtin:circle"), imu=("sim",), scenarios=("mmmagic",), bs=(4, 5),
            estimators=("eskf",), duration_s=6.0)


def _tiny_argv(out: Path, *extra: str) -> list[str]:
    return ["sweep", "--sequences", "builtin:lissajous,builtin:circle", "--imu", "sim", "--scenarios", "mmmagic",
            "--bs", "4,5", "--estimators", "eskf", "--duration-s", "6", "--out", str(out), "--no-progress", *extra]


def test_grid_expands_in_order_and_names_runs_by_what_they_compute(tmp_path):
    grid = SweepGrid(**{**TINY, "estimators": ("eskf", "graph"), "seeds": (0, 1)})
    specs = grid.runs()
    assert len(specs) == 2 * 2 * 2 * 2
    assert len({s.run_id for s in specs}) == len(specs)
    assert [s.seed for s in specs[:2]] == [0, 1] and specs[0].sequence == "builtin:lissajous"
    # a moved dataset keeps its run ids (the folder's name counts, not its path); an option does not
    a = RunSpec(sequence="/data/euroc/V1_01_easy", imu="real")
    assert a.run_id == RunSpec(sequence="/mnt/other/V1_01_easy", imu="real").run_id
    assert a.run_id != RunSpec(sequence="/data/euroc/V1_01_easy", imu="real", options={"zupt": True}).run_id
    assert RunSpec.from_dict(json.loads(json.dumps(a.__dict__))) == a


def test_paper_preset_is_the_papers_grid_on_the_sequences_found(euroc_dir):
    grid = SweepGrid.paper(euroc=str(euroc_dir))
    found, missing = grid.resolved_sequences()
    specs = grid.runs()
    assert len(found) + len(missing) == len(PAPER_SEQUENCES) == 6
    assert len(specs) == len(found) * 3 * 4 * 2
    assert {(s.imu, s.radio) for s in specs} == {("real", "quantized")}
    assert {s.estimator for s in specs} == {"graph", "eskf"} and {s.bs for s in specs} == {2, 3, 4, 5}
    v101 = [s for s in specs if s.sequence.endswith("V1_01_easy")]
    if v101 and not (euroc_dir / "V1_01_easy/mav0/state_groundtruth_estimate0").is_dir():
        assert v101[0].ground_truth.endswith("V1_01_easy_original.txt")  # the TUM file some copies ship


@pytest.mark.parametrize(("change", "error", "message"), [
    ({"estimators": ("eskff",)}, UnknownNameError, "Did you mean 'eskf'"),
    ({"scenarios": ("mmagic",)}, UnknownNameError, "Did you mean 'mmmagic'"),
    ({"sequences": ("/no/such/V9_09",)}, SweepError, "not found: /no/such/V9_09"),
    ({"options": {"*": {"lagg": 2}}}, SweepError, "unknown eskf option 'lagg'"),
    ({"options": {"graph": {"lag_s": 2}}}, SweepError, "not among the sweep's estimators"),
    ({"bs": (7,)}, SweepError, "2..5 BS, got n_bs=7"),
    ({"imu": ("real",)}, SweepError, "needs a EuRoC sequence"),
    ({"seeds": ()}, SweepError, "seeds list is empty"),
])
def test_grid_errors_come_before_any_run(change, error, message):
    with pytest.raises(error, match=message):
        SweepGrid(**{**TINY, **change}).runs()


def test_store_cuts_a_partial_last_line_refuses_corrupt_ones_and_a_second_writer(tmp_path):
    path = tmp_path / "records.jsonl"
    path.write_text('{"run_id": "a", "status": "ok"}\n{"run_id": "b", "sta')  # killed mid-write
    assert [r["run_id"] for r in read_records(path)] == ["a"]
    with ResultsStore(tmp_path) as store:
        store.append({"run_id": "c", "status": "ok"}, {"x": np.arange(3.0)})
        with pytest.raises(ResultsStoreError, match="another sweep is writing"), ResultsStore(tmp_path):
            pass
    assert path.read_text() == '{"run_id": "a", "status": "ok"}\n{"run_id": "c", "status": "ok"}\n'
    assert np.array_equal(load_arrays(tmp_path, "c")["x"], np.arange(3.0))
    path.write_text('{"run_id": "a"}\nnot json\n{"run_id": "c"}\n')
    with pytest.raises(ResultsStoreError, match="line 2: not a JSON record"):
        read_records(path)


def test_killing_a_sweep_halfway_and_rerunning_completes_only_the_rest(tmp_path):
    out = tmp_path / "sweep"
    argv = _tiny_argv(out, "--seeds", "0,1,2", "--backend", "serial", "--no-report")
    cmd = [sys.executable, "-m", "toa5g.cli", *argv]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    records = out / "records.jsonl"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:
        if records.is_file() and records.read_text().count("\n") >= 3:
            break
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    before = records.read_text()
    kept = before[: before.rfind("\n") + 1]  # a line cut by the kill is not a record
    n_kept = kept.count("\n")
    assert 3 <= n_kept < 12, "the sweep was not killed halfway"

    rerun = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert rerun.returncode == 0, rerun.stderr
    assert f"12 runs in {out}: {12 - n_kept} ran (0 failed), {n_kept} already recorded" in rerun.stdout
    after = records.read_text()
    assert after.startswith(kept)  # nothing done before the kill is lost or rewritten
    ids = [r["run_id"] for r in read_records(records)]
    assert len(ids) == len(set(ids)) == 12  # no run twice, none missing
    assert all((out / "runs" / f"{i}.npz").is_file() for i in ids)
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert "0 ran (0 failed), 12 already recorded" in again.stdout and records.read_text() == after


def _children(pid: int) -> list[int]:
    """The live processes whose parent is ``pid`` (from /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(stat.parent.name))
    return out


@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="reads /proc")
def test_killing_only_the_driver_ends_its_workers(tmp_path):
    argv = _tiny_argv(tmp_path / "sweep", "--seeds", "0,1,2,3,4,5", "--backend", "process", "--workers", "2",
                      "--no-report")
    proc = subprocess.Popen([sys.executable, "-m", "toa5g.cli", *argv], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 120
    workers: list[int] = []
    while time.monotonic() < deadline and len(workers) < 2 and proc.poll() is None:
        workers = [p for p in _children(proc.pid) if "spawn" in Path(f"/proc/{p}/cmdline").read_text(errors="replace")]
        time.sleep(0.1)
    assert len(workers) == 2, "the pool's workers did not start"
    time.sleep(3.0)  # they are importing and running now
    proc.kill()  # the driver only: its process group (the workers) is not signalled
    proc.wait()
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline and any(Path(f"/proc/{w}").exists() for w in workers):
        time.sleep(0.1)
    alive = [w for w in workers if Path(f"/proc/{w}").exists()
             and Path(f"/proc/{w}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"]
    for w in alive:  # leave nothing behind, whatever the outcome
        os.kill(w, signal.SIGKILL)
    assert not alive, f"workers {alive} outlived their driver"


def _broken_sequence(tmp_path: Path) -> Path:
    folder = tmp_path / "V9_99_broken"
    for sub in ("imu0", "state_groundtruth_estimate0"):
        (folder / "mav0" / sub).mkdir(parents=True)
        (folder / "mav0" / sub / "data.csv").write_text("#timestamp,a,b\n1,nan,oops\n")
    return folder


def test_a_failing_run_is_recorded_and_the_sweep_goes_on(tmp_path, capsys):
    out = tmp_path / "sweep"
    argv = ["sweep", "--sequences", f"builtin:lissajous,{_broken_sequence(tmp_path)}", "--imu", "sim",
            "--scenarios", "mmmagic", "--bs", "5", "--estimators", "eskf", "--duration-s", "6", "--out", str(out),
            "--no-progress", "--backend", "serial"]
    assert main(argv) == 1
    captured = capsys.readouterr()
    assert "1 runs failed" in captured.err and "--retry-failed" in captured.err
    records = read_records(out / "records.jsonl")
    assert [r["status"] for r in records] == ["ok", "error"]
    assert records[1]["error"]["type"] == "DatasetError" and "data.csv" in records[1]["error"]["message"]
    assert "V9_99_broken" in (out / "report.md").read_text().split("## Failed runs")[1]
    assert main(argv) == 1 and len(read_records(out / "records.jsonl")) == 2  # a failure is not redone ...
    assert main([*argv, "--retry-failed"]) == 1  # ... unless asked
    assert [r["status"] for r in read_records(out / "records.jsonl")] == ["ok", "error", "error"]


def test_process_workers_give_the_same_records_as_a_serial_run(tmp_path):
    serial = run_sweep(SweepGrid(**TINY), tmp_path / "serial", backend="serial", progress=False)
    parallel = run_sweep(SweepGrid(**TINY), tmp_path / "process", backend="process", workers=2, progress=False)
    assert serial.ran == parallel.ran == 4 and serial.failed == parallel.failed == 0
    assert [comparable(r) for r in serial.records] == [comparable(r) for r in parallel.records]
    assert len({r["pid"] for r in parallel.records}) == 2 and all(r["wall_s"] > 0 for r in parallel.records)


def test_ray_backend_on_a_local_cluster_matches_the_local_backend(tmp_path):
    pytest.importorskip("ray", reason='the Ray backend is an optional extra: pip install "toa5g[ray]"')
    local = run_sweep(SweepGrid(**TINY), tmp_path / "local", backend="process", workers=2, progress=False)
    assert main(_tiny_argv(tmp_path / "ray", "--backend", "ray", "--workers", "2", "--no-report")) == 0
    ray_records = read_records(tmp_path / "ray" / "records.jsonl")
    by_id = {r["run_id"]: r for r in ray_records}
    assert sorted(by_id) == sorted(r["run_id"] for r in local.records)
    for r in local.records:
        assert comparable(by_id[r["run_id"]]) == comparable(r)
        a, b = load_arrays(tmp_path / "local", r["run_id"]), load_arrays(tmp_path / "ray", r["run_id"])
        assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    assert {r["pid"] for r in ray_records}.isdisjoint({os.getpid()})


def test_config_file_and_flags_drive_the_same_grid(tmp_path, capsys):
    config = tmp_path / "sweep.toml"
    config.write_text('sequences = ["builtin:lissajous", "builtin:circle"]\nimu = "sim"\nscenarios = ["mmmagic"]\n'
                      'bs = [4, 5]\nestimators = ["eskf"]\nduration_s = 6.0\n'
                      f'out = "{tmp_path / "cfg"}"\n[options.eskf]\ngate_chi2 = 25\n')
    assert main(["sweep", "--config", str(config), "--dry-run"]) == 0
    from_file = capsys.readouterr().out
    assert main([*_tiny_argv(tmp_path / "cfg", "--option", "eskf:gate_chi2=25"), "--dry-run"]) == 0
    assert capsys.readouterr().out == from_file
    assert "4 runs, 0 recorded" in from_file and "[gate_chi2=25]" in from_file
    as_json = tmp_path / "sweep.json"  # keys spelled as the flags (duration-s) work too
    as_json.write_text(json.dumps({"sequences": ["builtin:lissajous", "builtin:circle"], "imu": "sim",
                                   "scenarios": "mmmagic", "bs": [4, 5], "estimators": "eskf", "duration-s": 6.0,
                                   "out": str(tmp_path / "cfg"), "option": ["eskf:gate_chi2=25"]}))
    assert main(["sweep", "--config", str(as_json), "--dry-run"]) == 0
    assert capsys.readouterr().out == from_file
    assert main(["sweep", "--config", str(config), "--seeds", "3", "--dry-run"]) == 0  # a flag overrides the file
    assert "seed3" in capsys.readouterr().out


@pytest.mark.parametrize(("argv", "message"), [
    (["sweep", "--sequences", "builtin:circle", "--imu", "sim"], "needs --out DIR"),
    (["sweep", "--out", "x"], "needs --sequences"),
    (["sweep", "--sequences", "builtin:circle", "--imu", "sim", "--out", "x", "--address", "auto"],
     "needs --backend ray"),
    (["sweep", "--config", "nope.toml", "--out", "x"], "no such file"),
    (["report", "/no/such/sweep"], "no records.jsonl"),
])
def test_sweep_cli_errors_are_clear(argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x").exists()  # refused before any results folder is made


def test_ray_backend_without_ray_says_how_to_get_it(tmp_path, monkeypatch):
    from toa5g._backends import BackendError

    monkeypatch.setitem(sys.modules, "ray", None)  # import ray → ImportError
    with pytest.raises(BackendError, match=r'pip install "toa5g\[ray\]"'):
        run_sweep(SweepGrid(**TINY), tmp_path / "out", backend="ray", progress=False)
    assert read_records(tmp_path / "out" / "records.jsonl") == []


@pytest.fixture(scope="module")
def paper_like_sweep(tmp_path_factory) -> Path:
    """A tiny real sweep whose records are relabelled as V1_01_easy runs with chosen ATEs, so the report's
    arithmetic can be checked against the paper's table by hand."""
    out = tmp_path_factory.mktemp("report")
    grid = SweepGrid(**{**TINY, "sequences": ("builtin:lissajous",), "estimators": ("eskf", "graph"),
                        "seeds": (0, 1)})
    records = run_sweep(grid, out, backend="serial", progress=False).records
    ates = {("eskf", 4): (0.40, 0.50), ("eskf", 5): (0.30, 0.34), ("graph", 4): (0.10, 0.12), ("graph", 5): (0.2, 0.3)}
    lines = []
    for r in records:
        r["spec"]["sequence"] = "/data/V1_01_easy"
        value = ates[(r["spec"]["estimator"], r["spec"]["bs"])][r["spec"]["seed"]]
        scored = r["summary"]["smoothed"] if r["spec"]["estimator"] == "graph" else r["summary"]
        scored["ate_m"] = value
        lines.append(json.dumps(r))
    (out / "records.jsonl").write_text("\n".join(lines) + "\n")
    return out


def test_report_puts_the_papers_values_and_our_ratios_in_its_layout(paper_like_sweep):
    paper = paper_results()
    p = {(a, bs): paper[("V101", "mmMAGIC-Indoor-LOS", a, bs)]["ate"] for a in ("eskf", "graph")
         for bs in (4, 5)}
    rows = build_rows(read_records(paper_like_sweep / "records.jsonl"))
    assert [(r.estimator, r.bs, r.evaluated) for r in rows] == [("eskf", 4, "online"), ("eskf", 5, "online"),
                                                               ("graph", 4, "smoothed"), ("graph", 5, "smoothed")]
    eskf5 = rows[1]
    assert eskf5.dataset == "V101" and eskf5.paper["ate"] == p[("eskf", 5)] == 0.3400
    assert eskf5.mean("ate") == pytest.approx(0.32) and eskf5.std("ate") == pytest.approx(np.std([0.3, 0.34], ddof=1))
    half = 12.7062047 * eskf5.std("ate") / np.sqrt(2)  # Student t, 1 degree of freedom, 97.5 %
    assert eskf5.ci95("ate") == pytest.approx((0.32 - half, 0.32 + half), rel=1e-6)
    assert eskf5.ratio("ate") == pytest.approx(0.32 / 0.34)
    c = comparison(rows)
    beaten = sum(np.mean(v) < p[k] for k, v in {("eskf", 4): (0.4, 0.5), ("eskf", 5): (0.3, 0.34),
                                                ("graph", 4): (0.1, 0.12), ("graph", 5): (0.2, 0.3)}.items())
    assert c["rows"] == 4 and c["beaten"]["ate"] == beaten
    assert c["worst"][0] == pytest.approx(max(r.ratio("ate") for r in rows))

    report = write_report(paper_like_sweep)
    md = (paper_like_sweep / "report.md").read_text()
    assert f"ATE lower than the paper's on {beaten} of 4 rows" in md
    assert "| V101 | mmmagic | eskf (online) | 5 | 0.320 ± 0.028 / 0.340 (0.94) |" in md
    avg = np.mean([0.45, 0.32])  # the paper's ATE_avg is over the BS counts of the row's group
    assert f"{avg:.3f} / {np.mean([p[('eskf', 4)], 0.34]):.3f}" in md
    import csv

    table = list(csv.DictReader(open(paper_like_sweep / "table.csv")))
    assert len(table) == 4 and float(table[1]["ate_mean"]) == pytest.approx(0.32)
    assert float(table[1]["paper_ate"]) == 0.34 and table[1]["seeds"] == "0 1"
    timing = (paper_like_sweep / "timing.csv").read_text()
    assert "graph_ms_per_optimization,mean,paper,3.08" in timing and "eskf_ms_per_predict_update,mean,toa5g," in timing
    pngs = [f for f in report.files if f.suffix == ".png"]
    assert {f.name for f in pngs} == {"trajectory_v1_01_easy_mmmagic.png", "ate_vs_bs.png", "error_cdf.png"}
    assert all(f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for f in pngs)


def test_packaged_paper_tables_equal_the_reference_copy(reference_dir):
    reference = reference_dir
    if not reference.is_dir():
        if os.environ.get("TOA5G_REQUIRE_DATA") == "1":
            pytest.fail(f"{reference} is missing")
        pytest.skip(f"{reference} is missing")
    from importlib.resources import files

    for ours, theirs in (("results.csv", "paper_results.csv"), ("timing.csv", "paper_timing.csv")):
        assert (files("toa5g") / "paper" / ours).read_text() == (reference / theirs).read_text()


def test_paper_run_ids_are_those_of_the_sweeps_before_deployments():
    # the ids these specs had before the deployment axis existed: an existing results folder resumes
    assert RunSpec(sequence="/x/V1_01_easy", scenario="3gpp", bs=3, estimator="graph", options={"zupt": True},
                   seed=2).run_id == "21efc0c09e7404e0"
    assert RunSpec(sequence="builtin:circle", imu="sim", radio="signal", detector="refined",
                   channel="/q/V1_01_easy/mmMAGIC_Indoor_LOS.npz").run_id == "2c8b8903616b3ab9"


def test_deployments_axis_takes_each_sites_own_defaults_and_names_runs_by_content(tmp_path):
    site = tmp_path / "hall.json"
    site.write_text(json.dumps({"name": "hall", "scenario": "3gpp", "room": {"min": [-4, -4, 0], "max": [4, 4, 3]},
                                "bs": [{"id": f"g{k}", "position": [4.5 * (-1) ** k, k - 1.5, 2.5]}
                                       for k in range(4)]}))
    grid = SweepGrid(sequences=("builtin:circle",), imu=("sim",), deployments=("paper", "factory", str(site)),
                     estimators=("eskf",), duration_s=4.0)
    specs = grid.runs()
    by_site = {d: [s for s in specs if s.deployment == d] for d in grid.deployments}
    assert [(s.scenario, s.bs) for s in by_site["factory"]] == [("industrial", 10)]
    assert [(s.scenario, s.bs) for s in by_site[str(site)]] == [("3gpp", 4)]
    assert len(by_site["paper"]) == 3 * 4  # the paper's own axes: its three scenarios, 2..5 BS
    moved = tmp_path / "moved.json"
    moved.write_text(site.read_text())
    assert RunSpec(sequence="builtin:circle", deployment=str(moved)).run_id == \
        RunSpec(sequence="builtin:circle", deployment=str(site)).run_id
    moved.write_text(site.read_text().replace("2.5", "2.6"))
    assert RunSpec(sequence="builtin:circle", deployment=str(moved)).run_id != \
        RunSpec(sequence="builtin:circle", deployment=str(site)).run_id
    with pytest.raises(SweepError, match=r"--deployments nowhere\.toml"):
        SweepGrid(sequences=("builtin:circle",), imu=("sim",), deployments=("nowhere.toml",)).runs()


def test_sweep_over_deployments_reports_rows_grouped_by_deployment(tmp_path):
    out = tmp_path / "sites"
    assert main(["sweep", "--sequences", "builtin:factory-aisle", "--imu", "sim", "--deployments", "paper,factory",
                 "--scenarios", "industrial", "--bs", "4", "--estimators", "eskf", "--duration-s", "5",
                 "--out", str(out), "--no-progress", "--no-figures", "--backend", "serial"]) == 0
    rows = build_rows(read_records(out / "records.jsonl"))
    assert sorted(r.setup for r in rows) == ["factory: sim IMU, quantized, first 5 s", "sim IMU, quantized, first 5 s"]
    factory = next(r for r in rows if r.setup.startswith("factory"))
    assert factory.paper is None and factory.bs == 4  # no paper number for another site
    report = (out / "report.md").read_text()
    assert "## factory: sim IMU, quantized" in report


def test_a_relative_folder_is_named_by_the_folder_it_is(tmp_path, monkeypatch):
    from toa5g.sweep import sequence_name

    (tmp_path / "V9_99_odd").mkdir()
    monkeypatch.chdir(tmp_path / "V9_99_odd")
    assert sequence_name(".") == "V9_99_odd" and sequence_name("./") == "V9_99_odd"
    assert RunSpec(sequence=".", imu="real").run_id == RunSpec(sequence=str(tmp_path / "V9_99_odd"), imu="real").run_id


def test_report_keeps_deployment_files_apart_by_content_even_when_called_paper():
    from toa5g.report import deployment_label

    spec = {"deployment": "/a/paper.toml"}
    a = deployment_label(spec, {"deployment": {"name": "paper", "hash": "0123456789ab"}})
    b = deployment_label({"deployment": "/b/paper.toml"}, {"deployment": {"name": "paper", "hash": "ba9876543210"}})
    assert a == "paper#012345" and b == "paper#ba9876" and deployment_label({"deployment": "paper"}) == "paper"
    assert deployment_label({}) == "paper" and deployment_label({"deployment": "factory:4"}) == "factory"
