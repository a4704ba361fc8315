"""A long mission onboard, the perception's memory (``max_images``) side by side: step time and memory
once the memory is full, and whether forgetting sooner costs reward.

1. Step time and memory (always): bench_regret's mission (the seed's Voronoi world of 8 topics, the
   underwater camera, the words perception on the vehicle's numpy path, the nearest predictor, regret;
   every pending request answered every 50 steps) flown for ``--steps`` steps. Per ``--window`` steps:
   median, p99 and max of the executive's step time, and the process's resident memory at the window's
   end. Each memory's mission runs in a process of its own (one's heap does not inflate the other's RSS),
   the processes flying in turns of 50 steps, one at a time: a change in the machine's speed falls on all.
2. Reward (``--reward-maps A-B``): the calibrated regime's worlds A..B (the paper's: one interesting topic
   of 8, 100 regions, 1-cell mixing; seed 0, whose maps 0-29 the published studies use), one trial,
   ``--steps`` steps, regret at ``--period``, run as the studies run it (the compiled kernels). Per map: the
   learned reward rate with each memory, and the seen and oracle modes' (which
   does not perceive, so its memory does not matter); then each memory's paired difference to the
   first, mean and 95 % CI over the maps.

The refinement steps (one in ten) are the tail: each re-quantises one word type of every remembered image.

Run: python benchmarks/bench_long_mission.py [--steps 4000] [--window 1000] [--max-images 1000,2000]
         [--reward-maps 40-45 [--period 10]] [--workers 2]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import multiprocessing
import statistics
from concurrent.futures import ProcessPoolExecutor

from corobot.shared.cli_support import comma_list, positive_int
from corobot.shared.threads import single_threaded_blas


def rss_mb() -> float:
    """This process's resident set now (Linux /proc)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096 / 2**20


def mission_worker(conn, max_images: int, seed: int) -> None:
    """A process flying bench_regret's mission with a memory of ``max_images``: told n, it flies n more steps
    and answers with their step times (s) and its RSS; told 0, it stops."""
    single_threaded_blas()
    from bench_regret import Mission

    from corobot.vehicle.perception import PerceptionConfig

    perception = PerceptionConfig(model="words", implementation="numpy", max_images=max_images)
    mission = Mission(seed, "learned", perception, "nearest")
    while n := conn.recv():
        times = [mission.step(mission.true_labels() if mission.t % 50 == 0 else ()) for _ in range(n)]
        conn.send((times, rss_mb()))


def step_times(memories: tuple[int, ...], steps: int, window: int, seed: int) -> list[str]:
    """Every memory's mission in its own process, flown in turns of up to 50 steps (one process at a time,
    so a change in the machine's speed falls on all alike); one line per memory and window."""
    import numpy as np
    from tqdm import tqdm

    spawn = multiprocessing.get_context("spawn")
    links, procs = [], []
    for k in memories:
        here, there = spawn.Pipe()
        proc = spawn.Process(target=mission_worker, args=(there, k, seed), daemon=True)
        proc.start()
        links.append(here)
        procs.append(proc)
    times: list[list[float]] = [[] for _ in memories]
    rss: list[list[float]] = [[] for _ in memories]
    try:
        chunk = math.gcd(50, window)  # every window ends at the end of a turn, where the RSS is read
        for done in tqdm(range(0, steps, chunk), desc="steps, in turns", unit="turn"):
            n = min(chunk, steps - done)
            for i, link in enumerate(links):
                link.send(n)
                got, mb = link.recv()
                times[i] += got
                if (done + n) % window == 0 or done + n == steps:
                    rss[i].append(mb)
    finally:
        for link in links:
            link.send(0)
        for proc in procs:
            proc.join(timeout=10)
    lines = []
    for i, k in enumerate(memories):
        for j, lo in enumerate(range(0, steps, window)):
            w = np.array(times[i][lo : lo + window]) * 1e3
            lines.append(
                f"max_images {k:5d}, steps {lo + 1:5d}-{lo + len(w):5d}: median {np.median(w):5.1f} ms, "
                f"p99 {np.percentile(w, 99):6.1f} ms, max {w.max():6.1f} ms; RSS {rss[i][j]:6.1f} MB"
            )
    return lines


def learned_reward(map_index: int, max_images: int, steps: int, period: float) -> tuple[int, int, float, float]:
    """(map, max_images, learned, seen, oracle reward rate) of one calibrated-regime mission."""
    single_threaded_blas()
    from corobot.sim.study import experiment as E
    from corobot.sim.study.rollout import run_mission

    config = E.StudyConfig(
        experiments=("voronoi",),
        n_maps=map_index + 1,
        n_steps=steps,
        periods=(period,),
        selectors=("regret",),
        observations=("learned", "seen", "oracle"),
        camera="underwater",
        interest="khot:1",
        n_regions=100,
        smoothing_cells=1.0,
    )
    topic_map, world = E.build_world(config, "voronoi", map_index)
    seed = E.trial_seed(config, "voronoi", map_index, 0)
    rates = []
    for observation in config.observations:
        mission = E.mission_config(config, "regret", period, None, observation)
        mission = dataclasses.replace(
            mission, perception=dataclasses.replace(mission.perception, max_images=max_images)
        )
        camera = E.unit_camera(config, topic_map, seed)() if observation == "learned" else None
        rates.append(run_mission(topic_map.z, world.interest, mission, trial_seed=seed, camera=camera).reward_rate)
    return map_index, max_images, rates[0], rates[1], rates[2]


def map_range(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    first, last = int(lo), int(hi or lo)
    if first < 0 or last < first:
        raise argparse.ArgumentTypeError(f"expected A-B with 0 <= A <= B, got {text!r}")
    return list(range(first, last + 1))


def t975(df: int) -> float:
    from scipy.stats import t

    return float(t.ppf(0.975, df))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=positive_int, default=4000, help="mission steps (default 4000)")
    p.add_argument("--window", type=positive_int, default=1000, help="steps per line of the step-time table")
    p.add_argument(
        "--max-images",
        type=comma_list(positive_int),
        default=(1000, 2000),
        help="perception memories to compare, comma-separated (default 1000,2000; the first is the reference)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the step-time mission's world")
    p.add_argument(
        "--reward-maps",
        type=map_range,
        default=None,
        help="also compare reward on these calibrated worlds, A-B (e.g. 40-45: none the published studies use)",
    )
    p.add_argument("--period", type=float, default=10.0, help="labelling period of the reward missions (steps)")
    p.add_argument("--workers", type=positive_int, default=2, help="processes for the reward missions")
    args = p.parse_args()
    for line in step_times(args.max_images, args.steps, args.window, args.seed):
        print(line, flush=True)
    if args.reward_maps is None:
        return
    from tqdm import tqdm

    jobs = [(m, k) for m in args.reward_maps for k in args.max_images]
    rates: dict[tuple[int, int], list[float]] = {}
    with ProcessPoolExecutor(max_workers=args.workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = [pool.submit(learned_reward, m, k, args.steps, args.period) for m, k in jobs]
        for f in tqdm(futures, desc="reward missions", unit="mission"):
            m, k, *rates[(m, k)] = f.result()
    first = args.max_images[0]
    print(f"\ncalibrated regime, {args.steps} steps, regret, period {args.period:g}: learned reward (cells/step)")
    print("| map | " + " | ".join(f"max_images {k}" for k in args.max_images) + " | seen | oracle |")
    print("|---:|" + "---:|" * (len(args.max_images) + 2))
    for m in args.reward_maps:
        cells = " | ".join(f"{rates[(m, k)][0]:.4f}" for k in args.max_images)
        print(f"| {m} | {cells} | {rates[(m, first)][1]:.4f} | {rates[(m, first)][2]:.4f} |")
    for k in args.max_images:
        mean = statistics.mean(rates[(m, k)][0] for m in args.reward_maps)
        oracle = statistics.mean(rates[(m, k)][2] for m in args.reward_maps)
        line = f"max_images {k}: mean {mean:.4f} ({mean / oracle:.2f} of the oracle's {oracle:.4f})"
        if k != first and len(args.reward_maps) > 1:
            d = [rates[(m, k)][0] - rates[(m, first)][0] for m in args.reward_maps]
            ci = t975(len(d) - 1) * statistics.stdev(d) / math.sqrt(len(d))
            line += f"; paired vs {first}: {statistics.mean(d):+.4f} ± {ci:.4f} (95 % CI over {len(d)} maps)"
        print(line)


if __name__ == "__main__":
    main()
