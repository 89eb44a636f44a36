"""Signal-level ToA chain speed: 5 BS at 5 Hz on one core, per scenario and detector.

Prints the cost per ToA, the real-time factor (simulated seconds per wall second), the channel
generator's cost, and two references measured in the same run: the statistical ``quantized`` range
model on the same epochs and the time-domain full-waveform receiver (per ToA).

    python benchmarks/bench_radio.py [--quick]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # one core, set before numpy loads
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402

import numpy as np  # noqa: E402
from _common import machine_line, median_time  # noqa: E402

from toa5g.radio import (  # noqa: E402
    DETECTORS,
    SCENARIOS,
    BsLayout,
    ChannelModel,
    RangeModel,
    SignalRadio,
    epoch_times,
    simulate_ranges,
    simulate_toa,
    time_domain_cir,
)


def bench_scenario(name: str, t: np.ndarray, p: np.ndarray, layout: BsLayout, repeats: int) -> list[str]:
    """Table rows of one scenario: every named detector, with the references."""
    rng = np.random.default_rng(0)
    n_toa, sim_s = len(t) * len(layout), float(t[-1] - t[0])
    model = ChannelModel(scenario=name)
    channels = model.generate(t, p, layout.p_WA, rng)
    gen = median_time(lambda: model.generate(t, p, layout.p_WA, np.random.default_rng(0)), repeats)
    stat = median_time(lambda: simulate_ranges(t, p, layout, SCENARIOS[name], RangeModel(), rng), repeats)
    ref = SignalRadio(scenario=name, detector="refined")
    link = channels.select([0], slice(0, 1))
    gains = link.gains[0, 0] / np.sqrt(link.power[0, 0])
    td = median_time(lambda: time_domain_cir(link.delays_s[0, 0], gains, ref.prs, ref.numerology, 0, 0, 10.0,
                                             ref.detector.oversampling, rng), repeats)
    rows = []
    for det in DETECTORS:
        radio = SignalRadio(scenario=name, detector=det)
        wall = median_time(lambda r=radio: simulate_toa(channels, r, rng), repeats)
        rows.append(f"{name:10s} {det:8s} {wall / n_toa * 1e3:8.3f} {sim_s / (wall + gen):12.1f} "
                    f"{gen / len(t) * 1e3:17.3f} {stat / n_toa * 1e3:17.4f} {td * 1e3:19.1f}")
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short run (CI smoke)")
    args = parser.parse_args()
    sim_s, repeats = (4.0, 2) if args.quick else (20.0, 5)
    layout = BsLayout.paper(5)
    t = epoch_times(0.0, sim_s, 5.0)
    p = np.c_[np.cos(t / 3.0), np.sin(t / 3.0), 1.0 + 0.2 * np.sin(t)]  # a slow loop in the room
    n_toa = len(t) * len(layout)
    print(f"# signal-level ToA chain: {len(layout)} BS, 5 Hz, {sim_s:g} s simulated ({n_toa} ToA), median of "
          f"{repeats}, one thread")
    print(f"# {machine_line()}")
    print(f"{'scenario':10s} {'detector':8s} {'ms/ToA':>8s} {'x real time':>12s} {'channel ms/epoch':>17s} "
          f"{'quantized ms/ToA':>17s} {'time-domain ms/ToA':>19s}")
    for name in SCENARIOS:
        for row in bench_scenario(name, t, p, layout, repeats):
            print(row)
    print("# x real time counts the channel generation and the receiver together")


if __name__ == "__main__":
    main()
