"""The ``toa5g`` command line: ``toa5g replay ...`` (open loop), ``toa5g hover ...`` and ``toa5g track ...``
(closed loop), ``toa5g sweep ...`` and ``toa5g report ...`` (experiments), ``toa5g place ...`` (base-station
placement)."""

from __future__ import annotations

import argparse
import errno
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from toa5g import __version__
from toa5g import _sweep_cli as sweep_cli
from toa5g._options import estimator_options_from, gains_from, parse_options  # noqa: F401  (the examples import it from here)


def _run_arguments(p: argparse.ArgumentParser, what: str) -> None:
    """The flags replay, hover and track share (``what`` names the run in the help texts)."""
    from toa5g.estimators import estimator_names
    from toa5g.radio import BUILTIN_DEPLOYMENTS, DETECTORS, MEASUREMENT_KINDS, RANGE_MODELS, SCENARIOS

    p.add_argument("--estimator", default="eskf", help=f"one of {', '.join(estimator_names())} [default: %(default)s]")
    p.add_argument("--deployment", default="paper", metavar="NAME|FILE",
                   help=f"the site: built-in {', '.join(BUILTIN_DEPLOYMENTS)} (NAME:K = its first K BS) or a "
                        "TOML/YAML/JSON deployment file (room, base stations, obstacles, radio) [default: %(default)s]")
    p.add_argument("--scenario", choices=sorted(SCENARIOS), default=None,
                   help="radio scenario of every BS [default: the deployment's; paper: mmmagic]")
    p.add_argument("--bs", type=int, default=None, metavar="K",
                   help="use the deployment's first K base stations (paper: 2..5) [default: all]")
    p.add_argument("--radio", choices=(*RANGE_MODELS, "signal", "file"), default=None,
                   help="gaussian/quantized: statistical range models; signal: PRS waveform through a multipath "
                        "channel, noise and a ToA detector; file (replay only): the ranges recorded in the "
                        "sequence's mav0/toa0/, as toa5g export writes them [default: the deployment's; paper: "
                        "quantized]")
    p.add_argument("--detector", choices=sorted(DETECTORS), default=None,
                   help="ToA detector of --radio signal [default: the deployment's; paper: paper]")
    p.add_argument("--measurement", choices=MEASUREMENT_KINDS, default="toa",
                   help="what the ranges measure: toa (the UE clock known, the paper's), pseudorange (the UE clock's "
                        "offset in every range), tdoa (differences to a reference BS), rtt (two-way ranges, every "
                        "2nd epoch); the clocks are the deployment's [clock] table [default: %(default)s]")
    p.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                   help="estimator option, repeatable (e.g. lag_s=2.0, robust=huber, policy=paper, gate_chi2=9, "
                        "quantization_aware=true)")
    p.add_argument("--seed", type=int, default=0, help="[default: %(default)s]")
    p.add_argument("--json", default=None, metavar="PATH", help=f"write the {what}'s result as JSON")
    p.add_argument("--rrd", default=None, metavar="PATH", help=f"write the {what} as a Rerun recording (.rrd)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (there is none without a terminal)")
    p.add_argument("--plot", default=None, metavar="PATH.png",
                   help=f"draw the {what}: path in xy and z(t) against the truth, position error with the filter's "
                        "3σ band, range errors per BS")


def _ground_truth_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--ground-truth", default=None, metavar="FILE",
                   help="ground-truth file to use instead of the folder's (ASL csv or TUM txt)")


_REPLAY_TEXTS = {
    "replay": ("replay a trajectory through IMU + ToA + an estimator and score it",
               "Replay a EuRoC sequence or a built-in trajectory: simulated or real IMU, simulated 5G ToA ranges, an "
               "estimator, ATE/RPE against ground truth."),
    "export": ("run a replay and write its IMU, ranges and truth for other tools",
               "A replay (the same flags), written to --out as a EuRoC ASL folder with a mav0/toa0/ range stream and "
               "its deployment, TUM files of the truth and the estimates (evo-ready) and a tidy ranges.csv. The "
               "folder replays again with toa5g replay --sequence DIR --imu real --radio file."),
}


def _replay_parser(sub: argparse._SubParsersAction, name: str = "replay") -> None:
    """``toa5g replay``, or ``toa5g export`` (the same flags and an ``--out`` folder)."""
    summary, description = _REPLAY_TEXTS[name]
    p = sub.add_parser(name, help=summary, description=description, epilog=METRICS_HELP,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sequence", default="builtin:lissajous",
                   help="EuRoC ASL folder (holding mav0/), a trajectory file (TUM .txt or ASL ground-truth .csv, "
                        "with --imu sim) or builtin:NAME (hover, circle, figure8, lissajous, factory-aisle, "
                        "factory-loop) [default: %(default)s]")
    _ground_truth_argument(p)
    p.add_argument("--imu", choices=("sim", "real"), default="sim",
                   help="sim: MuJoCo replay + IMU model; real: the dataset's IMU [default: %(default)s]")
    p.add_argument("--no-vibration", action="store_true", help="simulated IMU without rotor vibration")
    p.add_argument("--channel", default="model", metavar="model|FILE",
                   help="--radio signal channels: 'model' (generated, spatially consistent) or a stored-channel "
                        ".npz for this sequence and scenario [default: %(default)s]")
    snr = p.add_mutually_exclusive_group()
    snr.add_argument("--snr-db", type=float, default=None,
                     help="per-RE SNR of --radio signal [default: the deployment's; paper: 10]")
    snr.add_argument("--link-budget", action="store_true",
                     help="--radio signal SNR from the channel's path loss, 0 dBm, 7 dB noise figure")
    p.add_argument("--rate-hz", type=float, default=None, help="ToA rate [Hz] [default: the deployment's; paper: 5]")
    p.add_argument("--duration-s", type=float, default=None, help="use only the first seconds of the run")
    p.add_argument("--rpe-delta", type=int, default=1, help="RPE delta [frames at 200 Hz] [default: %(default)s]")
    p.add_argument("--traj-out", default=None, metavar="PATH", help="write the estimate as a TUM file")
    if name == "export":
        p.add_argument("--out", required=True, metavar="DIR",
                       help="the folder to write: a EuRoC ASL folder with mav0/toa0/ ranges, tum/, ranges.csv")
    else:
        p.add_argument("--export-dir", default=None, metavar="DIR",
                       help="also write the run's IMU, ranges and truth as a EuRoC-style folder (see toa5g export)")
    p.add_argument("--bag", choices=("mcap", "sqlite3"), default=None,
                   help="with the export, also a ROS 2 bag of the run in DIR/bag (sensor_msgs/Imu, PoseStamped "
                        "truth and estimates, toa5g_msgs/ToaRange, BS frames in /tf_static)")
    _run_arguments(p, "run")


def _run_replay(args: argparse.Namespace) -> int:
    from toa5g.env import ReplayConfig, run_replay, write_outputs

    export = getattr(args, "out", None) if args.command == "export" else args.export_dir
    _check_outputs(args, traj_out=args.traj_out)
    _refuse_no_ops(args, args.sequence)
    if args.no_vibration and args.imu == "real":
        raise ValueError("--no-vibration applies to --imu sim (the simulated IMU); the real IMU is what it is")
    recorded = args.radio == "file"
    if recorded:
        for flag, given in (("--scenario", args.scenario), ("--bs", args.bs), ("--detector", args.detector),
                            ("--snr-db", args.snr_db), ("--rate-hz", args.rate_hz)):
            if given is not None:
                raise ValueError(f"{flag} does not apply to --radio file: the recorded ranges come with the deployment "
                                 "they were made with (mav0/toa0/sensor.yaml)")
    deployment = "paper" if recorded else _deployment(args)
    if args.channel != "model" and (recorded or deployment.radio.model != "signal"):
        raise ValueError(f"--channel {args.channel} applies to --radio signal; this run's radio is "
                         f"{'file' if recorded else deployment.radio.model!r}")
    options = estimator_options_from(args.option, args.estimator)
    config = ReplayConfig(sequence=args.sequence, ground_truth=args.ground_truth, imu=args.imu,
                          vibration=not args.no_vibration, deployment=deployment, channel=args.channel,
                          estimator=args.estimator, seed=args.seed, duration_s=args.duration_s,
                          rpe_delta=args.rpe_delta, recorded_ranges=recorded, measurement=args.measurement)
    if args.bag and export is None:
        raise ValueError("--bag is written into the export folder: add --export-dir DIR (or use toa5g export)")
    result = run_replay(config, estimator_options=options, record_path=args.rrd, progress=not args.no_progress,
                        export=export, bag=args.bag)
    if args.plot:
        result.plot(args.plot)
    write_outputs(result, args.json, args.traj_out)
    print(format_summary(result.summary) + _recording_line(args.rrd))
    return 0


def _check_outputs(args: argparse.Namespace, **more: str | None) -> None:
    """Every output path of the command writable before the run starts (``--json``, ``--rrd``, ``--plot`` and
    ``more``)."""
    from toa5g.radio import check_output_path

    outputs = {"--json": (getattr(args, "json", None), None), "--rrd": (getattr(args, "rrd", None), ".rrd"),
               "--plot": (getattr(args, "plot", None), ".png")}
    outputs.update({f"--{k.replace('_', '-')}": (v, None) for k, v in more.items()})
    for flag, (path, suffix) in outputs.items():
        if path is not None:
            check_output_path(path, flag, suffix)


def _refuse_no_ops(args: argparse.Namespace, sequence: str) -> None:
    """Flags that would do nothing with this sequence are errors, not silently ignored."""
    if getattr(args, "ground_truth", None) and sequence.startswith("builtin:"):
        raise ValueError(f"--ground-truth applies to a EuRoC folder; {sequence} brings its own trajectory")


def _deployment(args: argparse.Namespace):
    """The run's deployment: ``--deployment`` with the shorthand flags applied over it; the signal chain's flags
    without the signal radio are errors (they would change nothing)."""
    from toa5g.radio import get_deployment

    deployment = get_deployment(args.deployment)
    snr = "link_budget" if getattr(args, "link_budget", False) else getattr(args, "snr_db", None)
    deployment = deployment.with_radio(scenario=args.scenario, bs=args.bs, model=args.radio, detector=args.detector,
                                       snr_db=snr, rate_hz=getattr(args, "rate_hz", None))
    if deployment.radio.model != "signal":
        for flag, given in (("--detector", args.detector), ("--snr-db", getattr(args, "snr_db", None)),
                            ("--link-budget", getattr(args, "link_budget", False) or None)):
            if given is not None:
                raise ValueError(f"{flag} applies to --radio signal (the PRS waveform chain); this run's radio is "
                                 f"{deployment.radio.model!r} (" + ("--radio" if args.radio else
                                 f"deployment {args.deployment}'s default") + ")")
    return deployment


def format_summary(s: dict) -> str:
    """A few readable lines for a replay summary."""
    ex, ey, ez = s["rmse_xyz_m"]
    tp, tu, ts = s["timing"]["predict"], s["timing"]["update"], s["timing"]["solve"]
    radio_detail = f"/{s['detector']} on {s['channel']}" if s["radio"] == "signal" else ""
    return "\n".join([
        f"toa5g {s['version']} replay: {s['sequence']} | imu={s['imu']} | {s['deployment']['name']} | "
        f"{s['scenario']} | {s['bs']} BS | radio={s['radio']}{radio_detail} (σ={s['range_sigma_m']:.3f} m) | "
        f"estimator={s['estimator']} | seed={s['seed']}",
        *([f"  ground truth: {s['ground_truth']['file']} ({s['ground_truth']['source']})"] if s.get("ground_truth")
          else []),
        f"  range error RMS {s['range_error']['rms_m']:.3f} m, {s['range_error']['beyond_3_sigma']} beyond 3σ"
        + _nlos_text(s),
        f"  duration {s['duration_s']:.1f} s, {s['n_poses']} poses, {s['n_ranges']} ranges, wall {s['wall_s']:.2f} s",
        f"  ATE {s['ate_m']:.3f} m (SE(3)-aligned {s['ate_se3_m']:.3f} m)   E_x {ex:.3f}  E_y {ey:.3f}  E_z {ez:.3f} m",
        f"  RPE {s['rpe_t_m']:.4f} m, {s['rpe_r_deg']:.3f} deg (delta {s['rpe_delta']['value']} "
        f"{s['rpe_delta']['unit']})",
        f"  timing: predict median {tp['median_ms'] * 1e3:.1f} µs, update median {tu['median_ms'] * 1e3:.1f} µs "
        f"per range" + (f", solve median {ts['median_ms']:.3f} ms ({ts['n']} solves)" if ts["n"] else ""),
        f"  smoothed ATE {_num(s['ate_smoothed_m'])} m | bound: filter {_num(s['bound_filter_m'])} m, smoother "
        f"{_num(s['bound_smooth_m'])} m | NEES {_num(s['nees_mean'], 1)} (6 if consistent; position "
        f"{_num(s.get('nees_position_mean'), 1)} of 3; truth's attitude offset {_num(s.get('attitude_offset_deg'), 1)}°"
        f" removed), NIS {_num(s['nis_mean'], 2)} (1) | gated ranges "
        f"{s['gated_ranges'] if s['gated_ranges'] is not None else '–'}" + _rejection_text(s)
        + (f" | zero-velocity updates {s['zero_velocity_updates']}" if s.get("zero_velocity_updates") else ""),
        *_imu_noise_text(s),
        *_consistency_text(s),
    ])


CONSISTENT = (0.5, 2.0)
"""A mean NEES/NIS within these multiples of its dof reads as consistent in the summary (a loose, common reading:
a χ² test of the mean over thousands of samples would be far tighter, and real data never passes it)."""

METRICS_HELP = """\
what the numbers mean:
  ATE        RMS position error against the truth, no alignment (the world frame is the truth's) [m];
             SE(3)-aligned: after the best rigid alignment (Umeyama); E_x/E_y/E_z: RMS per axis
  RPE        RMS error of the relative motion over delta frames (translation [m], rotation [deg])
  smoothed   the same for the estimator's offline smoothed track (RTS / batch; none for filters without one)
  bound      the posterior Cramér-Rao bound on the RMS position error of any filter / smoother with these models
  NEES       mean normalized estimation error squared, e'P⁻¹e of pose errors: about its dof (6; position alone 3)
             if the covariance is honest, well above it: the filter is overconfident, well below: too cautious
  NIS        mean normalized innovation squared of the fused ranges: about 1 if the range and state
             uncertainties together are honest
  gated      ranges the estimator refused (NLOS test, χ² gate); zero-velocity updates: epochs held at v = 0
"""


def consistency_word(value: float | None, dof: float) -> str:
    """``consistent``, ``overconfident (2.4× its dof)`` or ``too cautious (0.3× its dof)`` for a mean NEES/NIS."""
    if value is None or not math.isfinite(value):
        return "not available"
    ratio = value / dof
    if ratio > CONSISTENT[1]:
        return f"overconfident ({ratio:.1f}× its dof)"
    if ratio < CONSISTENT[0]:
        return f"too cautious ({ratio:.1f}× its dof)"
    return "consistent"


def _consistency_text(s: dict) -> list[str]:
    """One line that reads NEES and NIS in words (within 0.5-2× of their dof: consistent)."""
    if s.get("nees_mean") is None:
        return []
    words = [f"pose NEES {consistency_word(s['nees_mean'], 6)}",
             f"position NEES {consistency_word(s.get('nees_position_mean'), 3)}"]
    if s.get("nis_mean") is not None:
        words.append(f"range NIS {consistency_word(s['nis_mean'], 1)}")
    return ["  consistency: " + "; ".join(words)]


def _imu_noise_text(s: dict) -> list[str]:
    """One line with the IMU white noise measured at rest beside the declared one, when the replay found rest."""
    noise = s.get("imu_noise") or {}
    rest, declared = noise.get("at_rest"), noise.get("declared")
    if not rest:
        return []
    return [f"  IMU white noise at rest: accel {rest['accel']:.2e} m/s²/√Hz, gyro {rest['gyro']:.2e} rad/s/√Hz "
            f"(declared {declared['accel']:.2e}, {declared['gyro']:.2e}): the rest test's floor"]


def _rejection_text(s: dict) -> str:
    """`` (NLOS refused 97 %, LOS refused 0.4 %)`` for a run with obstructed links, else ""."""
    if s.get("rejected_nlos_fraction") is None:
        return ""
    los = s.get("rejected_los_fraction")
    return (f" (NLOS refused {100 * s['rejected_nlos_fraction']:.0f} %, LOS refused "
            f"{'–' if los is None else f'{100 * los:.1f}'} %)")


def _nlos_text(s: dict) -> str:
    """`` | NLOS 35 % of ranges (LOS RMS 0.01 m, NLOS RMS 9.8 m)`` for a run with obstructed links, else ""."""
    if not s.get("nlos_fraction"):
        return ""
    los, nlos = s["range_error"].get("los"), s["range_error"].get("nlos")
    return (f" | NLOS {100 * s['nlos_fraction']:.0f} % of ranges (LOS RMS {_num(los and los['rms_m'])} m, "
            f"NLOS RMS {_num(nlos and nlos['rms_m'])} m)")


def _num(value: float | None, digits: int = 3) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def _closed_loop_parser(sub: argparse._SubParsersAction, name: str) -> None:
    if name == "hover":
        p = sub.add_parser("hover", help="closed-loop hover: MuJoCo flight, IMU + ToA, estimator in the loop",
                           description="Hover at a target from a seeded random start; the geometric controller "
                                       "flies on the estimate (ToA5GHover-v0). Prints RMS/max error and the ATE.")
        p.add_argument("--seconds", type=float, default=30.0, help="flight time [s] [default: %(default)s]")
    else:
        p = sub.add_parser("track", help="closed-loop tracking of a built-in or EuRoC reference, estimator in the loop",
                           description="Follow a reference trajectory; the geometric controller flies on the "
                                       "estimate (ToA5GTrack-v0). Prints the RMS/max tracking error and the ATE.")
        p.add_argument("--reference", default="builtin:lissajous",
                       help="builtin:NAME (hover, circle, figure8, lissajous) or a EuRoC ASL folder "
                            "[default: %(default)s]")
        _ground_truth_argument(p)
        p.add_argument("--seconds", type=float, default=None, help="flight time [s] [default: the whole reference]")
    p.add_argument("--gain", action="append", default=[], metavar="KEY=VALUE",
                   help="geometric controller setting, repeatable: kp, kv, kr, kw, max_tilt_deg, "
                        "max_climb_accel_mps2, max_descent_accel_mps2, max_jump_rate_mps (e.g. max_jump_rate_mps=1)")
    p.add_argument("--export-dir", default=None, metavar="DIR",
                   help="also write the flight's IMU samples, ranges, truth and estimate as a EuRoC-style folder "
                        "(as toa5g export does for a replay): run your own estimator on exactly these streams")
    p.add_argument("--seeds", type=int, nargs="+", default=None, metavar="SEED",
                   help="fly these seeds at once in the batched vector env (the same flights as one --seed each) "
                        "and print them as a table; --json writes the list of results")
    _run_arguments(p, "flight")


def _run_closed_loop(args: argparse.Namespace) -> int:
    from toa5g.env import HoverConfig, TrackConfig, fly_hover, fly_track, write_json

    _check_outputs(args)
    if args.radio == "file":
        raise ValueError(f"--radio file replays recorded ranges; {args.command} flies a new flight, whose ranges are "
                         "simulated: pick gaussian, quantized or signal")
    if args.command == "track":
        _refuse_no_ops(args, args.reference)
    common = dict(estimator=args.estimator, deployment=_deployment(args), duration_s=args.seconds,
                  seed=args.seed, estimator_options=estimator_options_from(args.option, args.estimator),
                  measurement=args.measurement)
    gains = gains_from(args.gain)
    if args.seeds is not None:
        return _fly_seeds(args, common, gains)
    if args.command == "hover":
        r = fly_hover(HoverConfig(**common), gains=gains, record_path=args.rrd, progress=not args.no_progress,
                      plot_path=args.plot, export_dir=args.export_dir)
        what = ""
    else:
        r = fly_track(TrackConfig(reference=args.reference, ground_truth=args.ground_truth, **common),
                      gains=gains, record_path=args.rrd, progress=not args.no_progress, plot_path=args.plot,
                      export_dir=args.export_dir)
        what = f" {r['reference']} |"
    if args.json:
        write_json(args.json, r)
    settled = _num(r["rms_pos_err_settled_m"])
    radio = r["radio"] + (f"/{r['detector']}" if r["detector"] else "")
    print(f"toa5g {__version__} {args.command}:{what} {r['estimator']} | {r['deployment']['name']} | "
          f"{r['scenario']} | {r['bs']} BS | radio={radio} | seed={r['seed']}{_nlos_text(r)}\n"
          f"  {r['sim_s']:.1f} s flown in {r['wall_s']:.2f} s wall | "
          f"RMS error {r['rms_pos_err_m']:.3f} m "
          f"(after 5 s: {settled} m), max {r['max_pos_err_m']:.3f} m | estimator ATE {_num(r['ate_m'])} m"
          + (f"\n  terminated: {r['reason']}" if r["terminated"] else "") + _recording_line(args.rrd))
    return 0


def _fly_seeds(args: argparse.Namespace, common: dict, gains) -> int:
    """``--seeds``: every seed at once in the batched vector env (``fly_hovers`` / ``fly_tracks``), as a table."""
    from toa5g.env import HoverConfig, TrackConfig, fly_hovers, fly_tracks, format_flights, write_json

    for flag, value in (("--rrd", args.rrd), ("--plot", args.plot), ("--export-dir", args.export_dir)):
        if value is not None:
            raise ValueError(f"{flag} writes one flight; with --seeds, fly each seed with --seed for it")
    if args.command == "hover":
        rows = fly_hovers(HoverConfig(**common), args.seeds, gains=gains)
    else:
        rows = fly_tracks(TrackConfig(reference=args.reference, ground_truth=args.ground_truth, **common), args.seeds,
                          gains=gains)
    if args.json:
        write_json(args.json, rows)
    r = rows[0]
    radio = r["radio"] + (f"/{r['detector']}" if r["detector"] else "")
    crashed = sum(row["terminated"] for row in rows)
    settled = [row["rms_pos_err_settled_m"] for row in rows if row["rms_pos_err_settled_m"] is not None]
    print(format_flights(rows, f"toa5g {__version__} {args.command}: {len(rows)} seeds at once, {r['estimator']}, "
                               f"{r['bs']} BS, radio={radio}"))
    mean = f"mean RMS error after 5 s {sum(settled) / len(settled):.3f} m over {len(settled)} flights; " \
        if settled else ""
    print(f"  {mean}{crashed} of {len(rows)} ended early")
    return 0


def _recording_line(path: str | None) -> str:
    if path is None:
        return ""
    from pathlib import Path

    return f"\n  recording: {path} ({Path(path).stat().st_size / 1e6:.1f} MB; open with: rerun {path})"


def _place_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("place", help="choose base-station positions that minimize the posterior position bound",
                       description="Pick N base-station positions among candidate mounting points (all subsets where "
                                   "there are few, else greedy selection over a beam, plus swaps) that minimize the "
                                   "filter RMS of the posterior position bound (IMU + ranges) along a reference "
                                   "flight; print the bound for each N beside the deployment's own first N BS, and "
                                   "write the deployment with the chosen BS.")
    p.add_argument("--deployment", default="paper", metavar="NAME|FILE",
                   help="the site (room, obstacles, scenario, radio, ToA rate): a built-in name or a deployment "
                        "file; its own BS are the comparison [default: %(default)s]")
    p.add_argument("--candidates", default="ceiling-grid", metavar="FILE|ceiling-grid[:SPACING]",
                   help="mounting points: a CSV of x,y,z rows [m], a deployment file whose BS are the candidates, "
                        "or ceiling-grid (a grid 0.2 m below the room's ceiling, ~2 m apart, plus mid-height wall "
                        "points) [default: %(default)s]")
    p.add_argument("--bs", type=int, required=True, metavar="N", help="the most base stations to place")
    p.add_argument("--n-min", type=int, default=None, metavar="N",
                   help="the fewest base stations reported [default: min(3, --bs)]")
    p.add_argument("--sequence", default="builtin:lissajous",
                   help="EuRoC ASL folder, a trajectory file (TUM .txt or ASL .csv) or builtin:NAME "
                        "[default: %(default)s]")
    _ground_truth_argument(p)
    p.add_argument("--duration-s", type=float, default=None, help="use only the first seconds of the flight")
    p.add_argument("--rate-hz", type=float, default=None, help="ToA rate [Hz] [default: the deployment's]")
    p.add_argument("--nlos-sigma-m", type=float, default=None, metavar="SIGMA",
                   help="range sigma of a link the obstacles block [m]; inf drops such links [default: the LOS "
                        "sigma with the RMS of the deployment's NLOS excess delay]")
    p.add_argument("--no-swap", action="store_true", help="greedy selection only, no swap pass")
    p.add_argument("--beam-width", type=int, default=8, metavar="B",
                   help="grow the B best sets of N-1 at each step (1: plain greedy) [default: %(default)s]")
    p.add_argument("--refine", type=int, default=3, metavar="R",
                   help="refine the R best sets of the beam by swap passes at each N [default: %(default)s]")
    p.add_argument("--exhaustive-sets", type=int, default=20_000, metavar="S",
                   help="score every N-subset of the candidates where there are at most S (about 3 ms each on a "
                        "2-minute flight) [default: %(default)s]")
    p.add_argument("--out", default=None, metavar="PATH",
                   help="write the deployment with the chosen --bs base stations (TOML/YAML/JSON by suffix)")
    p.add_argument("--json", default=None, metavar="PATH", help="write the placement result as JSON")


def _run_place(args: argparse.Namespace) -> int:
    from toa5g.env import format_placement, place_base_stations

    _check_outputs(args, out=args.out)
    _refuse_no_ops(args, args.sequence)
    result = place_base_stations(args.deployment, args.candidates, args.bs, args.sequence,
                                 ground_truth=args.ground_truth, duration_s=args.duration_s, rate_hz=args.rate_hz,
                                 n_min=args.n_min, swap=not args.no_swap, beam_width=args.beam_width,
                                 refine=args.refine, exhaustive_sets=args.exhaustive_sets,
                                 nlos_sigma_m=args.nlos_sigma_m)
    if args.json:
        result.write_json(args.json)
    text = format_placement(result)
    if args.out:
        path = result.save(args.out)
        text += f"\n  wrote {path} ({result.n_bs} BS)"
    print(text)
    return 0


def _check_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("check", help="plausibility checks of a dataset (units, quaternion order, jumps, overlap)",
                       description="Load a EuRoC ASL folder (or a trajectory file) and compare its IMU and ground "
                                   "truth with each other and with physics: accelerometer in m/s², gyro in rad/s, "
                                   "gravity where the attitude puts it, no jumps, the streams overlapping. Exit 1 "
                                   "when a check fails.")
    p.add_argument("path", help="a EuRoC ASL folder (holding mav0/) or a TUM/ASL trajectory file")
    _ground_truth_argument(p)


def _run_check(args: argparse.Namespace) -> int:
    from toa5g.env import SplineMotion, load_euroc, load_trajectory_file
    from toa5g.env._plausibility import check_sequence, format_findings

    path = Path(args.path).expanduser()
    if path.is_file():
        truth, imu = load_trajectory_file(path), None
    else:
        seq = load_euroc(path, args.ground_truth)
        truth, imu = seq.ground_truth, seq.imu
    findings = check_sequence(truth, imu, SplineMotion(truth))
    failed = sum(f.level == "error" for f in findings)
    print(f"toa5g {__version__} check: {path}" + (f" (ground truth {args.ground_truth})" if args.ground_truth else "")
          + "\n" + format_findings(findings) + f"\n  {'FAILED' if failed else 'clean'}: {failed} errors, "
          f"{sum(f.level == 'warning' for f in findings)} warnings")
    return 1 if failed else 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="toa5g", description="5G ToA + IMU MAV localization toolkit.")
    parser.add_argument("--version", action="version", version=f"toa5g {__version__}")
    parser.add_argument("--debug", action="store_true",
                        help="show the full traceback of an error instead of its one-line message")
    sub = parser.add_subparsers(dest="command")
    _replay_parser(sub)
    _replay_parser(sub, "export")
    _closed_loop_parser(sub, "hover")
    _closed_loop_parser(sub, "track")
    _check_parser(sub)
    sweep_cli.add_parsers(sub)
    _place_parser(sub)
    args = parser.parse_args(["replay"] if argv is None and len(sys.argv) == 1 else argv)
    if args.command is None:
        parser.print_help()
        return 2
    from toa5g._backends import BackendError
    from toa5g._store import ResultsStoreError

    commands = {"replay": _run_replay, "export": _run_replay, "hover": _run_closed_loop, "track": _run_closed_loop,
                "sweep": sweep_cli.run_sweep_command, "report": sweep_cli.run_report_command, "check": _run_check,
                "place": _run_place}
    try:
        return commands[args.command](args)
    except BrokenPipeError:  # `toa5g ... | head`: the reader left; nothing to say
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # the flush at exit would raise again
        return 0
    except (ValueError, OSError, FloatingPointError, BackendError, ResultsStoreError) as exc:
        if args.debug:
            raise
        parser.exit(2, f"toa5g: error: {_one_line(exc)}\n")


def _one_line(exc: BaseException) -> str:
    """The message of an expected failure (our checks' ValueErrors, OS errors on a named file) as one line."""
    if isinstance(exc, OSError) and exc.strerror:  # PermissionError, IsADirectoryError, disk full, ...
        where = f"{exc.filename}: " if exc.filename else ""
        fix = {errno.ENOSPC: " (the disk is full: free space or write elsewhere)",
               errno.EACCES: " (check the permissions, or write elsewhere)",
               errno.EROFS: " (a read-only file system: write elsewhere)"}.get(exc.errno, "")
        return f"{where}{exc.strerror}{fix}"
    return " ".join(str(exc).split()) or type(exc).__name__


if __name__ == "__main__":
    sys.exit(main())
