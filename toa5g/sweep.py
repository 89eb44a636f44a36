"""Sweeps: a grid of replay runs (deployments × sequences × scenarios × BS counts × estimators × radio models × seeds),
one task function that any backend runs, and its record format.

    from toa5g.sweep import SweepGrid, run_sweep
    grid = SweepGrid.paper(euroc="~/data/euroc")          # the paper's 6 × 3 × 4 × 2 grid, real IMU
    run_sweep(grid, "results/paper", backend="process")   # resumable: finished runs are skipped

Every run is a :class:`RunSpec`; its ``run_id`` is a hash of what the run computes (sequence name, not its
path, so a moved dataset keeps its results). :func:`run_task` turns a spec into one record (``status`` ok
or error, never an exception) plus a few decimated arrays for the plots.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import socket
import time
import traceback
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from toa5g import __version__

PAPER_SEQUENCES = ("V1_01_easy", "V1_02_medium", "V1_03_difficult", "V2_01_easy", "V2_02_medium", "V2_03_difficult")
PAPER_SCENARIOS = ("industrial", "3gpp", "mmmagic")
PAPER_BS = (2, 3, 4, 5)
PAPER_ESTIMATORS = ("graph", "eskf")
PAPER_NAMES = {name: name[:2] + name[3:5] for name in PAPER_SEQUENCES}  # V1_01_easy → V101
TRAJECTORY_HZ = 10.0  # decimation of the stored trajectories (plots)
ERROR_HZ = 20.0  # decimation of the stored position-error samples (CDFs)


class SweepError(ValueError):
    """A sweep that cannot run as asked (unknown names, missing data, bad options)."""


def ground_truth_override(folder: Path) -> str | None:
    """The ground-truth file to use for a EuRoC folder without the ASL one (None: the folder's own, or none found;
    the replay then says so). The same search as every other entry point (``toa5g.env.find_ground_truth``): some
    copies of V1_01_easy ship only ``groundtruth_tum/V1_01_easy_original.txt``."""
    from toa5g.env import DatasetError, find_ground_truth

    try:
        path, source = find_ground_truth(folder)
    except DatasetError:
        return None
    return None if source == "ASL csv" else str(path)


def sequence_name(sequence: str) -> str:
    """``builtin:NAME`` as it is, a folder by its name (``V1_01_easy``; ``.`` by the name of the folder it is)."""
    return sequence if sequence.startswith("builtin:") else Path(os.path.abspath(os.path.expanduser(sequence))).name


@dataclass(frozen=True, kw_only=True)
class RunSpec:
    """One replay run of a sweep (the fields of :class:`toa5g.env.ReplayConfig` it sets, plus options)."""

    sequence: str
    ground_truth: str | None = None
    imu: str = "real"
    deployment: str = "paper"
    scenario: str = "mmmagic"
    bs: int = 5
    radio: str = "quantized"
    detector: str = "paper"
    channel: str = "model"
    estimator: str = "eskf"
    options: dict[str, Any] = field(default_factory=dict)
    seed: int = 0
    duration_s: float | None = None
    measurement: str = "toa"

    @property
    def run_id(self) -> str:
        """16 hex digits naming what the run computes (paths reduced to file names; a deployment other than the
        paper's by its content hash, so an edited file is a new run and a moved one is not)."""
        identity = {**dataclasses.asdict(self), "sequence": sequence_name(self.sequence),
                    "ground_truth": self.ground_truth and Path(self.ground_truth).name,
                    "channel": Path(self.channel).name}
        if self.measurement == "toa":
            del identity["measurement"]  # nor do those from before the measurement kinds
        if self.deployment == "paper":
            del identity["deployment"]  # the ids of runs from before deployments existed stay valid
        else:
            from toa5g.radio import get_deployment

            identity["deployment"] = get_deployment(self.deployment).content_hash
        text = json.dumps(identity, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    @property
    def label(self) -> str:
        radio = self.radio + (f"/{self.detector}" if self.radio == "signal" else "")
        opts = " ".join(f"{k}={v}" for k, v in sorted(self.options.items()))
        site = "" if self.deployment == "paper" else f"{Path(self.deployment).stem} "
        kind = "" if self.measurement == "toa" else f" {self.measurement}"
        return (f"{site}{sequence_name(self.sequence)} {self.imu} {self.scenario} {self.bs}BS {radio}{kind} "
                f"{self.estimator}"
                + (f" [{opts}]" if opts else "") + f" seed{self.seed}")

    def replay_config(self):  # -> toa5g.env.ReplayConfig (imported lazily: workers pay MuJoCo once)
        from toa5g.env import ReplayConfig

        return ReplayConfig(sequence=self.sequence, ground_truth=self.ground_truth, imu=self.imu,
                            deployment=self.site(), channel=self.channel, estimator=self.estimator, seed=self.seed,
                            duration_s=self.duration_s, recorded_ranges=self.radio == "file",
                            measurement=self.measurement)

    def site(self):  # -> toa5g.radio.Deployment
        """The run's deployment with the grid's scenario, BS count, radio and detector applied (``file``: the one
        stored with the sequence's recorded ranges)."""
        from toa5g.radio import get_deployment

        if self.radio == "file":
            from toa5g.env._replay import recorded_deployment

            return recorded_deployment(self.sequence)
        base = get_deployment(self.deployment)
        return base.with_radio(scenario=None if self.scenario == base.scenario else self.scenario, bs=self.bs,
                               model=self.radio, detector=self.detector)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RunSpec:
        return cls(**data)


def split_options(items: Iterable[str]) -> dict[str, dict[str, Any]]:
    """``KEY=VALUE`` (every estimator) or ``NAME:KEY=VALUE`` (one estimator) → {"*" or NAME: options}."""
    from toa5g._options import parse_options

    out: dict[str, dict[str, Any]] = {}
    for item in items:
        scope, sep, rest = item.partition(":")
        if not sep or "=" in scope:
            scope, rest = "*", item
        out.setdefault(scope, {}).update(parse_options([rest]))
    return out


@dataclass(frozen=True, kw_only=True)
class SweepGrid:
    """The axes of a sweep; :meth:`runs` expands them into run specs, checked before anything runs.

    Args:
        sequences: EuRoC ASL folders, or names inside ``euroc``, or ``builtin:NAME`` (with ``imu=("sim",)``).
        deployments: sites (built-in names or deployment files); default the paper's. The scenarios, bs, radios
            and detectors axes apply to each; None takes the deployment's own (the paper: all three scenarios,
            2..5 BS, quantized).
        euroc: folder holding the sequences given by name.
        imu: ``real`` (the dataset's IMU, the paper's setting) and/or ``sim``.
        scenarios, bs, estimators, radios, seeds: the grid's other axes.
        detectors: ToA detectors of the ``signal`` radio (ignored by the statistical ones).
        measurements: what the ranges measure (``toa``, ``pseudorange``, ``tdoa``, ``rtt``; not with ``radio=file``,
            whose recorded rows carry their own).
        channel: ``signal`` radio channels: ``model`` (generated) or ``quadriga`` (stored files in
            ``quadriga/<SEQUENCE>/<MODEL>.npz``).
        options: estimator options, ``{"*": every estimator, NAME: that one}``.
        duration_s: crop every run to its first seconds (None: whole sequences).
        missing_ok: skip sequences that are not found (the ``--paper`` preset runs on what is there).
    """

    sequences: tuple[str, ...]
    euroc: str | None = None
    imu: tuple[str, ...] = ("real",)
    deployments: tuple[str, ...] = ("paper",)
    scenarios: tuple[str, ...] | None = None
    bs: tuple[int, ...] | None = None
    estimators: tuple[str, ...] = PAPER_ESTIMATORS
    radios: tuple[str, ...] | None = None
    detectors: tuple[str, ...] | None = None
    measurements: tuple[str, ...] = ("toa",)
    channel: str = "model"
    quadriga: str | None = None
    seeds: tuple[int, ...] = (0,)
    options: dict[str, dict[str, Any]] = field(default_factory=dict)
    duration_s: float | None = None
    missing_ok: bool = False

    @classmethod
    def paper(cls, **overrides: Any) -> SweepGrid:
        """The paper's evaluation: 6 EuRoC sequences × 3 scenarios × 2..5 BS × graph/ESKF, real IMU,
        quantized ToA, on whichever of the sequences are found."""
        return cls(**{"sequences": PAPER_SEQUENCES, "missing_ok": True, **overrides})

    def resolved_sequences(self) -> tuple[list[str], list[str]]:
        """(sequences found, as paths or builtin names; sequences missing)."""
        found, missing = [], []
        for item in self.sequences:
            if item.startswith("builtin:"):
                found.append(item)
                continue
            path = Path(item).expanduser()
            if not path.is_dir() and self.euroc is not None:
                path = Path(self.euroc).expanduser() / item
            (found if (path / "mav0").is_dir() else missing).append(str(path) if path.is_dir() else item)
        return found, missing

    def runs(self) -> list[RunSpec]:
        """Every run of the grid, in a stable order; raises :class:`SweepError` on anything it cannot run."""
        from toa5g.estimators import estimator_names
        from toa5g.radio import SCENARIOS, check_measurement, get_deployment, get_scenario
        from toa5g.radio._errors import unknown_name

        found, missing = self.resolved_sequences()
        if missing and not self.missing_ok:
            raise SweepError(f"sequences not found: {', '.join(missing)}; pass EuRoC ASL folders (holding mav0/) "
                             f"or names inside --euroc (now {self.euroc})")
        if not found:
            raise SweepError(f"none of the sequences {', '.join(self.sequences)} found under --euroc {self.euroc}; "
                             "download EuRoC MAV (ASL format) and pass its folder")
        for names, valid, kind in ((self.estimators, estimator_names(), "estimator"),
                                   (self.scenarios or (), SCENARIOS, "scenario")):
            for name in names:
                if name not in valid:
                    raise unknown_name(kind, name, valid)
        for scope in self.options:
            if scope != "*" and scope not in self.estimators:
                raise SweepError(f"--option {scope}:...: {scope!r} is not among the sweep's estimators "
                                 f"({', '.join(self.estimators)})")
        for kind in self.measurements:
            check_measurement(kind)
        for axis in ("imu", "deployments", "scenarios", "bs", "estimators", "radios", "detectors", "seeds",
                     "measurements"):
            if getattr(self, axis) is not None and not getattr(self, axis):
                raise SweepError(f"the sweep's {axis} list is empty; give at least one value")
        sites = {}
        for name in self.deployments:
            try:
                sites[name] = get_deployment(name)
            except (ValueError, KeyError) as exc:
                raise SweepError(f"--deployments {name}: {exc}") from None
        specs = []
        for name, site in sites.items():
            paper = name == "paper"
            scenarios = self.scenarios or (PAPER_SCENARIOS if paper else (site.scenario,))
            counts = self.bs or (PAPER_BS if paper else (len(site.bs),))
            radios = self.radios or (site.radio.model,)
            for sequence in found:
                ground_truth = None if sequence.startswith("builtin:") else ground_truth_override(Path(sequence))
                for imu, scenario, radio in ((i, s, r) for i in self.imu for s in scenarios for r in radios):
                    bs_counts = counts
                    if radio == "file":  # recorded ranges: their own deployment's scenario and BS, once
                        if scenario != scenarios[0]:
                            continue
                        recorded = RunSpec(sequence=sequence, radio="file").site()
                        scenario, bs_counts = recorded.scenario, (len(recorded.bs),)
                    channel = "model"
                    if radio == "signal" and self.channel == "quadriga":
                        channel = str(Path(self.quadriga or ".") / sequence_name(sequence)
                                      / f"{get_scenario(scenario).channel_model}.npz")
                    detectors = (self.detectors or (site.radio.detector,)) if radio == "signal" else ("paper",)
                    kinds = ("toa",) if radio == "file" else self.measurements
                    for bs, detector, kind in ((b, d, k) for b in bs_counts for d in detectors for k in kinds):
                        for estimator in self.estimators:
                            options = {**self.options.get("*", {}), **self.options.get(estimator, {})}
                            specs += [RunSpec(sequence=sequence, ground_truth=ground_truth, imu=imu,
                                              deployment=name, scenario=scenario, bs=bs, radio=radio,
                                              detector=detector, channel=channel, estimator=estimator,
                                              options=options, seed=seed, duration_s=self.duration_s,
                                              measurement=kind)
                                      for seed in self.seeds]
        if not any(s.radio == "signal" for s in specs):
            for given, what in ((self.detectors, "detectors"), (self.channel == "quadriga", "channel quadriga")):
                if given:
                    raise SweepError(f"--{what} applies to the signal radio, and no run of this grid uses it "
                                     f"(radios: {', '.join(sorted({s.radio for s in specs}))}); add --radio signal")
        self._check(specs)
        return specs

    @staticmethod
    def _check(specs: list[RunSpec]) -> None:
        """Build every distinct config and estimator once, so a typo fails now and not in run 57."""
        from toa5g.estimators import InitialState, make_estimator

        seen_configs, seen_estimators = set(), set()
        prior = InitialState(t=0.0, p_WB=np.zeros(3), q_WB=np.array([1.0, 0.0, 0.0, 0.0]))
        for spec in specs:
            key = (spec.sequence, spec.imu, spec.deployment, spec.scenario, spec.bs, spec.radio, spec.detector,
                   spec.channel)
            if key not in seen_configs:
                seen_configs.add(key)
                try:
                    spec.replay_config()
                except (ValueError, FileNotFoundError) as exc:
                    raise SweepError(f"{spec.label}: {exc}") from None
            key = (spec.estimator, json.dumps(spec.options, sort_keys=True))
            if key not in seen_estimators:
                seen_estimators.add(key)
                try:
                    make_estimator(spec.estimator, prior, **spec.options)
                except (TypeError, ValueError) as exc:
                    raise SweepError(f"estimator {spec.estimator!r} with options {spec.options}: {exc}") from None


def _decimate(t: np.ndarray, rate_hz: float) -> np.ndarray:
    """Indices of ``t`` at about ``rate_hz`` (the first sample of each 1/rate_hz bin)."""
    bins = np.floor((t - t[0]) * rate_hz).astype(np.int64)
    return np.flatnonzero(np.r_[True, np.diff(bins) > 0])


def _run_arrays(result) -> dict[str, np.ndarray]:
    """Decimated trajectories (online, smoothed, reference) and position errors of a replay result."""
    from toa5g.estimators import associate

    ref = result.reference
    out: dict[str, np.ndarray] = {}
    tracks = {"online": (result.t, result.p_WB)}
    if result.smoothed is not None:
        tracks["smoothed"] = result.smoothed[:2]
    for name, (t, p) in tracks.items():
        i_est, i_ref = associate(t, ref.t, max_diff=0.01)
        t_m = t[i_est]
        err = np.linalg.norm(p[i_est] - ref.p_WB[i_ref], axis=1)
        keep = _decimate(t_m, TRAJECTORY_HZ)
        out[f"t_{name}"] = t_m[keep]
        out[f"p_{name}"] = p[i_est][keep].astype(np.float32)
        out[f"p_ref_{name}"] = ref.p_WB[i_ref][keep].astype(np.float32)
        out[f"err_{name}"] = err[_decimate(t_m, ERROR_HZ)].astype(np.float32)
    return out


def run_task(spec: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, np.ndarray] | None]:
    """Run one spec (a ``RunSpec`` as a dict; an ``_export`` key: also export the run to that folder, see
    ``toa5g.env.export_run``; a ``_record`` key: also write it as a Rerun recording there); never raises for a
    failing run.

    Returns:
        (record, arrays): ``record`` has ``run_id``, ``status`` (``ok`` or ``error``), ``spec``, the replay
        ``summary`` or the ``error`` (type, message, traceback), ``wall_s`` and where it ran; ``arrays`` are
        the decimated tracks and errors for the plots (None for a failed run).
    """
    from toa5g.env import json_safe, run_replay

    spec = dict(spec)
    export, record_path = spec.pop("_export", None), spec.pop("_record", None)
    run = RunSpec.from_dict(spec)
    start = time.perf_counter()
    record: dict[str, Any] = {"run_id": run.run_id, "status": "ok", "spec": dataclasses.asdict(run),
                              "summary": None, "error": None}
    arrays = None
    try:
        result = run_replay(run.replay_config(), estimator_options=dict(run.options), export=export,
                            record_path=record_path)
        record["summary"] = json_safe(result.summary)
        arrays = _run_arrays(result)
    except Exception as exc:  # a failing run is a record, not the end of the sweep
        record["status"] = "error"
        record["error"] = {"type": type(exc).__name__, "message": str(exc), "traceback": traceback.format_exc()}
    record.update(wall_s=time.perf_counter() - start, host=socket.gethostname(), pid=os.getpid(),
                  finished_utc=datetime.now(UTC).isoformat(timespec="seconds"), version=__version__)
    return record, arrays


VOLATILE = ("wall_s", "host", "pid", "finished_utc")
"""Record fields that say where and when a run ran, not what it computed."""


def comparable(record: Mapping[str, Any]) -> dict[str, Any]:
    """A record without its volatile fields (wall times, host, timings): equal for equal computations."""
    out = {k: v for k, v in record.items() if k not in VOLATILE}
    if out.get("summary"):
        out["summary"] = {k: v for k, v in out["summary"].items() if k not in ("wall_s", "timing")}
    if out.get("error"):
        out["error"] = {k: v for k, v in out["error"].items() if k != "traceback"}
    return out


@dataclass
class SweepOutcome:
    """What a :func:`run_sweep` call did: the grid's records (newest per run) and the counts."""

    records: list[dict[str, Any]]
    total: int
    skipped: int
    ran: int
    failed: int
    wall_s: float


def run_sweep(grid: SweepGrid | Iterable[RunSpec], out: str | os.PathLike, backend: str = "process",
              workers: int | None = None, address: str | None = None, retry_failed: bool = False,
              progress: bool = True, export_dir: str | os.PathLike | None = None,
              rrd_dir: str | os.PathLike | None = None) -> SweepOutcome:
    """Run every spec of ``grid`` not yet recorded in ``out``; each record is written as its run ends.

    Args:
        grid: a :class:`SweepGrid` or the run specs themselves.
        out: results folder (``records.jsonl``, ``runs/*.npz``, ``sweep.json``); created if needed.
        backend: ``serial``, ``process`` (default, ``workers`` processes, default all cores) or ``ray``.
        address: Ray cluster address (None: a local Ray instance).
        retry_failed: also rerun the runs whose last record is an error.
        progress: a progress bar with ETA on stderr (only in a terminal).
        export_dir: also export every run that runs now to ``export_dir/<run_id>/`` (a EuRoC-style folder with
            its ranges and TUM tracks, ``toa5g export``); runs already recorded are not rerun for it.
        rrd_dir: also write every run that runs now as a Rerun recording ``rrd_dir/<run_id>.rrd``.
    """
    from toa5g._backends import check_backend, execute
    from toa5g._machine import machine_line
    from toa5g._progress import progress_bar
    from toa5g._store import ResultsStore, latest_records

    check_backend(backend, workers, address)
    specs = grid.runs() if isinstance(grid, SweepGrid) else list(grid)
    specs = list({s.run_id: s for s in specs}.values())  # a grid naming a value twice runs it once
    start = time.perf_counter()
    with ResultsStore(out) as store:
        latest = latest_records(store.records())
        pending = [s for s in specs if s.run_id not in latest
                   or (retry_failed and latest[s.run_id]["status"] != "ok")]
        manifest = {"version": __version__, "machine": machine_line(), "runs": len(specs), "backend": backend,
                    "grid": dataclasses.asdict(grid) if isinstance(grid, SweepGrid) else None}
        (store.folder / "sweep.json").write_text(json.dumps(manifest, indent=2) + "\n")
        failed = 0
        with progress_bar(len(specs), "sweep", "run", progress, initial=len(specs) - len(pending)) as bar:
            try:
                items = [dataclasses.asdict(s) for s in pending]
                for key, folder, suffix in (("_export", export_dir, ""), ("_record", rrd_dir, ".rrd")):
                    if folder is not None:
                        root = Path(folder).expanduser().absolute()
                        root.mkdir(parents=True, exist_ok=True)
                        items = [{**item, key: str(root / f"{s.run_id}{suffix}")}
                                 for item, s in zip(items, pending, strict=True)]
                for i, (record, arrays) in execute(run_task, items, backend, workers, address):
                    store.append(record, arrays)
                    latest[record["run_id"]] = record
                    failed += record["status"] != "ok"
                    bar.set_postfix_str(f"{pending[i].label}: {record['wall_s']:.1f} s"
                                        + ("" if record["status"] == "ok" else f" FAILED ({record['error']['type']})"))
                    bar.update()
            except BaseException:
                bar.leave = False  # the error's one line follows; no half-drawn bar above it
                raise
    return SweepOutcome(records=[latest[s.run_id] for s in specs], total=len(specs),
                        skipped=len(specs) - len(pending), ran=len(pending), failed=failed,
                        wall_s=time.perf_counter() - start)
