"""Estimator cost: ESKF predict/update, the paper's vector-update ESKF, GTSAM iSAM2 and fixed-lag updates.

A built-in Lissajous flight (simulated IMU with vibration, mmMAGIC quantized ranges, 5 BS at 5 Hz)
is fed to each estimator; the medians are printed beside the paper's timings, and the graph's
per-update cost is compared between the first and the last minute of the flight (flat = bounded).
The same flight's ranges as pseudoranges and TDoA give the cost of each measurement kind beside ``toa``.

``range µs`` is one range's update alone (a range after the first of its epoch; the first also opens the epoch:
its rest test and zero-velocity update); ``update µs`` is a whole epoch of 5 ranges with what it leaves to the
next message (closing the epoch, the EP window). A graph ``solve`` is everything its epoch costs after the IMU:
the iSAM2 update(s), reading the newest node out (where iSAM2 back-substitutes), its marginal covariance.

    python benchmarks/bench_estimators.py [--quick] [--minutes 10]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from _common import machine_line

from toa5g.env import ImuNoiseModel, QuadrotorPhysics, VibrationModel, builtin_motion
from toa5g.estimators import InitialState, make_estimator
from toa5g.radio import BsLayout, ClockModel, MeasurementMaker, RangeMeasurement, RangeModel, simulate_ranges

PAPER_ESKF_MS = 0.39  # per predict + update cycle, V101 (paper_timing.csv)
PAPER_GRAPH_MS = 3.08  # per optimization, V101


def flight(duration_s: float, seed: int = 0, kind: str = "toa") -> tuple[list, InitialState]:
    """Time-ordered IMU + range messages of a built-in flight (ranges of measurement ``kind``), and its prior."""
    rng = np.random.default_rng(seed)
    motion = builtin_motion("lissajous", duration_s)
    t = np.arange(motion.t_start, motion.t_end, 0.005)
    kin = motion.evaluate(t)
    imu, _ = ImuNoiseModel(vibration=VibrationModel()).apply(QuadrotorPhysics().ideal_imu(kin), rng)
    t_toa = np.arange(motion.t_start, motion.t_end, 0.2)
    layout = BsLayout.paper(5)
    maker = MeasurementMaker(kind, ClockModel(), layout.names, layout.p_WA, kin.p_WB[0], np.random.default_rng(seed))
    offset = None if kind == "toa" else np.array([maker.offsets_m(float(t)) for t in t_toa])  # the UE's sample clock
    ranges = simulate_ranges(t_toa, motion.evaluate(t_toa).p_WB, layout, "mmmagic", RangeModel(), rng,
                             offset_m=offset)
    ranges = [z for k in range(len(t_toa)) for z in maker(ranges[5 * k:5 * k + 5], clocked=True)]
    msgs = sorted([(s.t, 0, s) for s in imu.samples()] + [(z.t, 2, z) for z in ranges], key=lambda m: m[:2])
    return [m for _, _, m in msgs], InitialState(t=t[0], p_WB=kin.p_WB[0], q_WB=kin.q_WB[0], v_WB=kin.v_WB[0])


def timed_run(name: str, msgs: list, initial: InitialState, **options) -> dict[str, np.ndarray]:
    """Per-IMU-sample predict times, per-epoch update times and the graph's own solve times.

    An epoch's update time is the time of its ranges plus the excess (over the median predict) of the
    message that follows them: estimators that defer work to the next message are charged for it.
    """
    est = make_estimator(name, initial, **options)
    clock = time.perf_counter
    dt = np.empty(len(msgs))
    for i, m in enumerate(msgs):
        start = clock()
        est.process(m)
        dt[i] = clock() - start
    is_range = np.array([isinstance(m, RangeMeasurement) for m in msgs])
    predict = dt[~is_range]
    closes = np.flatnonzero(is_range[:-1] & ~is_range[1:]) + 1  # first message after an epoch's ranges
    epoch = np.add.reduceat(np.where(is_range, dt, 0.0), np.flatnonzero(is_range & ~np.r_[False, is_range[:-1]]))
    epoch = epoch[:len(closes)] + np.maximum(dt[closes] - np.median(predict), 0.0)
    later = is_range & np.r_[False, is_range[:-1]]  # a range after another of its epoch: its update alone
    return {"predict": predict, "epoch": epoch, "range": dt[later], "solve": np.array(getattr(est, "update_s", []))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short flight (CI smoke)")
    parser.add_argument("--minutes", type=float, default=10.0, help="length of the growth test flight")
    args = parser.parse_args()
    short_s, long_s = (20.0, 60.0) if args.quick else (60.0, 60.0 * args.minutes)
    print("# estimator cost, built-in Lissajous, sim IMU, mmMAGIC quantized ranges, 5 BS at 5 Hz; medians")
    print(f"# {machine_line()}")
    msgs, initial = flight(short_s)
    n_epochs = sum(isinstance(m, RangeMeasurement) for m in msgs) // 5
    print(f"\n{'estimator':30s} {'predict µs':>11s} {'(mean)':>7s} {'range µs':>9s} {'update µs (5 ranges)':>21s} "
          f"{'predict + update µs':>20s} {'paper cycle µs':>15s}")
    for label, name, options in (("eskf (cells + 2 s EP window)", "eskf", {}),
                                 ("eskf, Gaussian update", "eskf", {"quantization_aware": False}),
                                 ("eskf-paper", "eskf-paper", {}),
                                 ("eskf, 40 ms covariance blocks", "eskf", {"cov_block_s": 0.04})):
        t = timed_run(name, msgs, initial, **options)
        pred, upd = np.median(t["predict"]) * 1e6, np.median(t["epoch"]) * 1e6
        per_range = np.median(t["range"]) * 1e6 if len(t["range"]) else float("nan")  # eskf-paper: fused at the end
        print(f"{label:30s} {pred:11.1f} {np.mean(t['predict']) * 1e6:7.1f} {per_range:9.1f} {upd:21.1f} "
              f"{pred + upd:20.1f} {PAPER_ESKF_MS * 1e3:15.0f}")
    print(f"\n{'graph':24s} {'solve ms median':>16s} {'p95 ms':>8s} {'solves':>7s} {'paper ms':>9s}")
    for label, options in (("iSAM2, nodes at epochs", {}), ("iSAM2, paper policy", {"policy": "paper"}),
                           ("fixed-lag 2 s", {"lag_s": 2.0}), ("iSAM2, cell likelihood", {"quantization_aware": True})):
        s = timed_run("graph", msgs, initial, **options)["solve"]
        print(f"{label:24s} {np.median(s) * 1e3:16.3f} {np.percentile(s, 95) * 1e3:8.3f} {len(s):7d} "
              f"{PAPER_GRAPH_MS:9.2f}")
    print(f"# {n_epochs} range epochs in {short_s:g} s")

    print("\n# measurement kinds (the same flight; the ESKF by default, with cells where a kind has them, and with "
          "the Gaussian update): medians, and the ratio to toa in the same mode")
    print(f"{'kind':12s} {'eskf update µs':>15s} {'÷ toa':>6s} {'Gaussian µs':>12s} {'÷ toa':>6s} "
          f"{'graph solve ms':>15s} {'÷ toa':>6s}")
    base = None
    for kind in ("toa", "pseudorange", "tdoa"):
        msgs_k, initial_k = flight(short_s, kind=kind)
        upd = np.median(timed_run("eskf", msgs_k, initial_k)["epoch"]) * 1e6
        plain = np.median(timed_run("eskf", msgs_k, initial_k, quantization_aware=False)["epoch"]) * 1e6
        solve = np.median(timed_run("graph", msgs_k, initial_k)["solve"]) * 1e3
        base = base or (upd, plain, solve)
        print(f"{kind:12s} {upd:15.1f} {upd / base[0]:6.2f} {plain:12.1f} {plain / base[1]:6.2f} {solve:15.3f} "
              f"{solve / base[2]:6.2f}")

    msgs, initial = flight(long_s)
    print(f"\n# growth over a {long_s / 60:g}-minute flight: median solve of the first and the last minute; the "
          "two graphs take the flight's messages in turn, so both see the same machine, and the fixed-lag one, "
          "whose window is bounded, is the yardstick of its drift")
    print(f"{'graph':24s} {'first min ms':>13s} {'last min ms':>12s} {'growth':>8s} {'÷ fixed-lag growth':>19s}")
    configs = {"fixed-lag 2 s": {"lag_s": 2.0}, "iSAM2, nodes at epochs": {}}
    graphs = {label: make_estimator("graph", initial, **options) for label, options in configs.items()}
    for m in msgs:
        for est in graphs.values():
            est.process(m)
    growth = {}
    for label, est in graphs.items():
        s = np.array(est.update_s)
        first, last = np.median(s[:300]) * 1e3, np.median(s[-300:]) * 1e3
        growth[label] = last / first
        relative = growth[label] / growth["fixed-lag 2 s"]
        print(f"{label:24s} {first:13.3f} {last:12.3f} {100 * (growth[label] - 1):+7.0f}% "
              f"{100 * (relative - 1):+18.0f}%")

if __name__ == "__main__":
    main()
