"""ToA5GHover-v0 speed: simulated seconds per CPU second with IMU + ToA + estimator, vs a bare MuJoCo loop; and
the batched vector env (``vectorization_mode="vector_entry_point"``) at N vehicles, in vehicle-seconds per CPU second.

All run the same model at the same 1 kHz physics rate in this process, one thread, in interleaved rounds; the
reset cost is the median of repeated ``reset()`` calls. Then the batched env's physics alone, two ways (one MuJoCo
model holding a block of vehicles, or ``mujoco.rollout`` over one-vehicle states), its reset cost and memory per
vehicle, and (``--profile``) where its time goes.

    python benchmarks/bench_env.py [--quick] [--profile]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # one core, set before numpy loads
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import cProfile  # noqa: E402
import pstats  # noqa: E402
import time  # noqa: E402

import gymnasium as gym  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from _common import machine_line, median_time  # noqa: E402
from mujoco import rollout  # noqa: E402

import toa5g  # noqa: E402, F401  (registers ToA5GHover-v0)
from toa5g.env import QuadrotorPhysics, ToA5GHoverEnv, ToA5GVectorEnv  # noqa: E402
from toa5g.env._dynamics import QuadrotorDynamics, QuadrotorFleet  # noqa: E402
from toa5g.radio import get_deployment  # noqa: E402


def bare_loop(sim_s: float) -> float:
    """CPU seconds for ``sim_s`` of mj_step at hover thrust (no Python work besides the loop)."""
    phys = QuadrotorPhysics()
    phys.reset()
    n = round(sim_s / phys.model.opt.timestep)
    start = time.process_time()
    for _ in range(n):
        mujoco.mj_step(phys.model, phys.data)
    return time.process_time() - start


def env_loop(sim_s: float, estimator: str, radio: str, wrapped: bool = False) -> float:
    """CPU seconds for ``sim_s`` of ToA5GHover-v0 holding its target (``wrapped``: as ``gym.make`` returns it,
    with Gymnasium's order-enforcing and env-checker wrappers)."""
    kwargs = dict(estimator=estimator, radio=radio, episode_s=sim_s + 1.0)
    env = gym.make("ToA5GHover-v0", **kwargs) if wrapped else ToA5GHoverEnv(**kwargs)
    env.reset(seed=0)
    hold = np.zeros(4, dtype=np.float32)
    start = time.process_time()
    for _ in range(round(sim_s * env.unwrapped.control_hz)):
        env.step(hold)
    return time.process_time() - start


def batched_loop(sim_s: float, n: int) -> float:
    """CPU seconds for ``sim_s`` of the batched env with ``n`` vehicles (ESKF, quantized ToA) holding their target."""
    env = ToA5GVectorEnv(n, estimator="eskf", radio="quantized", episode_s=sim_s + 1.0)
    env.reset(seed=0)
    hold = np.zeros((n, 4), np.float32)
    start = time.process_time()
    for _ in range(round(sim_s * 100)):
        env.step(hold)
    return time.process_time() - start


def physics_alone(n: int, steps: int) -> dict[str, float]:
    """µs of CPU per vehicle and physics step for ``n`` vehicles at hover thrust: ``QuadrotorFleet`` at block sizes
    (one MuJoCo model per block, one ``mj_step`` call per block) and ``mujoco.rollout`` over one-vehicle states."""
    site = get_deployment("paper")
    single = QuadrotorDynamics(None, site)
    hover = single.mass * 9.81 / 4
    out = {}
    for block in (1, 8, 16, 64):
        fleet = QuadrotorFleet(n, None, site, block)
        for i in range(n):
            single.reset_state(np.array([0.05 * i - 1.6, 0.0, 1.5]), np.array([1.0, 0, 0, 0]))
            fleet.set_state(i, single)
        cmd = np.full((n, 4), hover)
        start = time.process_time()
        for _ in range(steps // 5):
            fleet.advance(cmd, 5)
        out[f"one model per {block} vehicles (mj_step per block)"] = (time.process_time() - start) / steps / n * 1e6
    m, d = single.model, single.data
    single.reset_state(np.array([0.0, 0.0, 1.5]), np.array([1.0, 0, 0, 0]))
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    control_spec = mujoco.mjtState.mjSTATE_CTRL | mujoco.mjtState.mjSTATE_XFRC_APPLIED
    s0 = np.empty(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d, s0, spec)
    state0 = np.tile(s0, (n, 1))
    control = np.zeros((n, 5, mujoco.mj_stateSize(m, control_spec)))
    control[:, :, : m.nu] = hover
    states, sensors = np.empty((n, 5, len(s0))), np.empty((n, 5, m.nsensordata))
    models, datas = [m] * n, [mujoco.MjData(m)]
    start = time.process_time()
    for _ in range(steps // 5):
        rollout.rollout(models, datas, state0, control, control_spec=control_spec, nstep=5, state=states,
                        sensordata=sensors, skip_checks=True)
        state0 = states[:, -1]
    out["mujoco.rollout over one-vehicle states"] = (time.process_time() - start) / steps / n * 1e6
    return out


def rss_bytes() -> int:
    """This process's resident memory [bytes] (Linux; 0 elsewhere)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError):
        return 0


CONFIGS = (("truth", "quantized", False), ("eskf", "quantized", False), ("eskf", "quantized", True),
           ("graph", "quantized", False))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short run (CI smoke)")
    parser.add_argument("--profile", action="store_true", help="also profile the batched env at N = 64")
    args = parser.parse_args()
    sim_s, repeats = (2.0, 1) if args.quick else (10.0, 5)
    sizes = (1, 16) if args.quick else (1, 16, 64, 256)
    print(f"# ToA5GHover-v0, 1 kHz physics, 100 Hz control, {sim_s:g} s simulated per run, one thread; each of "
          f"{repeats} rounds runs the bare loop, then every env: medians over the rounds, and of each round's "
          "ratio to its own bare loop (this VM's speed drifts within seconds)")
    print(f"# {machine_line()}")
    bare, cpu = [], {config: [] for config in CONFIGS}
    batched = {n: [] for n in sizes}
    for _ in range(repeats):
        bare.append(bare_loop(sim_s))
        for config in CONFIGS:
            cpu[config].append(env_loop(sim_s, *config))
        for n in sizes:  # a shorter flight for many vehicles: about the same CPU time per run
            batched[n].append(batched_loop(max(sim_s * 16 / max(n, 16), 0.5), n) / max(sim_s * 16 / max(n, 16), 0.5))
    print(f"{'loop':72s} {'sim s per CPU s':>16s} {'x slower than bare':>19s}")
    print(f"{'bare MuJoCo mj_step loop':72s} {sim_s / np.median(bare):16.0f} {1.0:19.1f}")
    for (estimator, radio, wrapped), times in cpu.items():
        label = f"env: IMU + {radio} ToA + {estimator}{' (gym.make, with its wrappers)' if wrapped else ''}"
        ratio = np.median(np.array(times) / np.array(bare))
        print(f"{label:72s} {sim_s / np.median(times):16.1f} {ratio:19.2f}")
    env = ToA5GHoverEnv(estimator="eskf")
    reset_s = median_time(lambda: env.reset(seed=1), 5 if args.quick else 20)
    print(f"# reset(): {reset_s * 1e3:.2f} ms median (state write + the episode's IMU noise draw; no recompilation)")
    single = sim_s / np.median(cpu[("eskf", "quantized", False)])
    print()
    print("# batched vector env (ToA5GVectorEnv: gym.make_vec(..., vectorization_mode='vector_entry_point')), IMU + "
          "quantized ToA + eskf, holding the target; per vehicle: simulated s per CPU s, and the ratio of its cost "
          "per vehicle to the bare one-vehicle loop's")
    print(f"{'vehicles':>8s} {'vehicle-s per CPU s':>20s} {'x bare loop cost':>17s} {'x single env throughput':>24s}")
    for n, per_s in batched.items():
        rate = n / np.median(per_s)
        print(f"{n:8d} {rate:20.1f} {sim_s / np.median(bare) / rate:17.2f} {rate / single:24.2f}")
    n_phys = 16 if args.quick else 64
    print()
    print(f"# physics alone, {n_phys} vehicles at hover thrust, 5-step blocks: CPU us per vehicle and physics step "
          f"(the bare one-vehicle loop: {np.median(bare) / sim_s * 1e3:.2f})")
    for label, us in physics_alone(n_phys, 200 if args.quick else 2000).items():
        print(f"{label:60s} {us:8.2f}")
    n_mem = 16 if args.quick else 256
    before = rss_bytes()
    envs = ToA5GVectorEnv(n_mem, estimator="eskf", radio="quantized", episode_s=30.0)
    envs.reset(seed=0)
    hold = np.zeros((n_mem, 4), np.float32)
    for _ in range(100):
        envs.step(hold)
    grown = rss_bytes() - before
    reset_s = median_time(lambda: envs.reset(seed=1), 3)
    print(f"# batched reset(): {reset_s / n_mem * 1e3:.2f} ms per vehicle (N = {n_mem}); memory: "
          f"{grown / n_mem / 1e6:.2f} MB per vehicle after 1 s of 30 s episodes (resident-set growth; the "
          "episode's IMU noise and the estimator's records grow with the flight)")
    if args.profile:
        envs = ToA5GVectorEnv(64, estimator="eskf", radio="quantized", episode_s=31.0)
        envs.reset(seed=0)
        hold = np.zeros((64, 4), np.float32)
        profile = cProfile.Profile()
        profile.runcall(lambda: [envs.step(hold) for _ in range(300)])
        print("# where the batched env's time goes (N = 64, 3 s; cProfile, its own overhead included):")
        pstats.Stats(profile).sort_stats("tottime").print_stats(12)


if __name__ == "__main__":
    main()
