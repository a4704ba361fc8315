"""The vehicle process's footprint in a default rehearsal: resident memory and CPU per mission step.

    .venv/bin/python benchmarks/bench_vehicle_footprint.py [--steps 40] [--time-scale 1] [--observation learned]
    .venv/bin/python benchmarks/bench_vehicle_footprint.py --against ../baseline [--rounds 3]

Runs ``corobot rehearse`` (the default: learned observation, underwater camera, whoi-psk5, the oracle bot)
and samples the vehicle process from /proc every 0.5 s: its resident set (VmRSS; VmHWM, the peak, at the
end) and its CPU time (utime + stime). Printed: RSS after start-up, at the end and at its peak (MB), and
CPU-s per step over the mission (the process's CPU from its first step to its last, divided by the steps,
so imports and start-up are not counted), and which of the heavy libraries the vehicle no longer needs
(numba/LLVM, SciPy, scikit-learn, scikit-image: about 180 MB together) it has mapped (/proc/PID/maps).
The vehicle is meant for an embedded computer: issue 20's target is RSS <= 200 MB at --time-scale 1.
Only /proc is read: Linux only. The machine's load changes the CPU figure: compare runs taken in turn --
``--against PATH`` does that, alternating this checkout with another one (a ``git worktree add`` of an
older commit, with its own ``.venv``) and printing each one's median and the per-round ratio.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
CLK_TCK = os.sysconf("SC_CLK_TCK")


def children(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:  # ppid
            out.append(int(entry.name))
    return out


def cmdline(pid: int) -> list[str]:
    try:
        return (Path("/proc") / str(pid) / "cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return []


def sample(pid: int) -> tuple[float, float, float] | None:
    """(VmRSS MB, VmHWM MB, CPU s) of ``pid``, or None once it is gone."""
    try:
        status = (Path("/proc") / str(pid) / "status").read_text()
        fields = (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    kb = {
        line.split(":")[0]: float(line.split()[1])
        for line in status.splitlines()
        if line.startswith(("VmRSS", "VmHWM"))
    }
    cpu = (int(fields[11]) + int(fields[12])) / CLK_TCK
    return kb.get("VmRSS", 0.0) / 1024, kb.get("VmHWM", 0.0) / 1024, cpu


HEAVY = ("llvmlite", "numba", "scipy", "sklearn", "skimage")


def heavy_mapped(pid: int) -> list[str]:
    """The HEAVY packages with a shared library or file mapped into ``pid`` (one of their extension modules)."""
    try:
        maps = (Path("/proc") / str(pid) / "maps").read_text()
    except OSError:
        return []
    return [name for name in HEAVY if f"/site-packages/{name}/" in maps]


def steps_done(out: Path) -> int:
    """Mission steps the vehicle has stored (one observation per step)."""
    obs = out / "vehicle" / "observations.jsonl"
    try:
        return sum(1 for _ in obs.open())
    except OSError:
        return 0


@dataclass(frozen=True)
class Footprint:
    rss_start_mb: float
    rss_end_mb: float
    peak_mb: float
    cpu_per_step_s: float
    steps: tuple[int, int]
    heavy: tuple[str, ...]
    status: int | None


def measure(python: str, root: Path, args: argparse.Namespace) -> Footprint:
    """One ``corobot rehearse`` run by ``python`` from the checkout ``root``; its vehicle's footprint."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        argv = [python, "-m", "corobot", "rehearse", "--steps", str(args.steps), "--time-scale", str(args.time_scale)]
        argv += ["--observation", args.observation, "--out", str(out)]
        rehearse = subprocess.Popen(argv, cwd=root, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        vehicle = None
        first = last = None  # (steps, cpu) at the first and last sample with steps moving
        peak = rss_start = rss_end = 0.0
        heavy: set[str] = set()
        while rehearse.poll() is None:
            if vehicle is None:
                vehicle = next((c for c in children(rehearse.pid) if "vehicle" in cmdline(c)[3:4]), None)
            elif (s := sample(vehicle)) is not None:
                rss, hwm, cpu = s
                n = steps_done(out)
                peak = max(peak, hwm)
                heavy.update(heavy_mapped(vehicle))
                rss_end = rss if rss > 0 else rss_end  # a zombie reads 0
                if n >= 1 and first is None:
                    first, rss_start = (n, cpu), rss
                if first is not None and n > (last or first)[0]:  # the CPU when a step is first seen done, so
                    last = (n, cpu)  # the vehicle's time after its last step (the end's handshake) is not counted
            time.sleep(0.5)
        if first is None or last is None or last[0] == first[0]:
            raise SystemExit(
                f"bench: the rehearsal ({root}) ended (status {rehearse.returncode}) before the vehicle ran two steps"
            )
        return Footprint(
            rss_start_mb=rss_start,
            rss_end_mb=rss_end,
            peak_mb=peak,
            cpu_per_step_s=(last[1] - first[1]) / (last[0] - first[0]),
            steps=(first[0], last[0]),
            heavy=tuple(sorted(heavy)),
            status=rehearse.returncode,
        )


def report(f: Footprint) -> None:
    print(f"  RSS after the first step {f.rss_start_mb:7.1f} MB")
    print(f"  RSS at the last sample   {f.rss_end_mb:7.1f} MB")
    print(f"  RSS peak (VmHWM)         {f.peak_mb:7.1f} MB   (target <= 200 MB)")
    print(f"  CPU per step             {1000 * f.cpu_per_step_s:7.1f} ms   (steps {f.steps[0]}..{f.steps[1]})")
    print(f"  heavy libraries mapped   {', '.join(f.heavy) or 'none'}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=40, help="mission steps of the rehearsal")
    p.add_argument("--time-scale", type=float, default=1.0, help="rehearse's --time-scale (the target is at 1)")
    p.add_argument("--observation", default="learned", help="rehearse's --observation (oracle, learned, ...)")
    p.add_argument(
        "--against",
        type=Path,
        help="another checkout (with its own .venv, e.g. a git worktree of an older commit) to measure in turn "
        "with this one, --rounds times each, alternating: the baseline beside the same load",
    )
    p.add_argument("--rounds", type=int, default=3, help="with --against: runs of each checkout (default 3)")
    args = p.parse_args()
    head = f"corobot rehearse --observation {args.observation} --steps {args.steps} --time-scale {args.time_scale:g}"
    if args.against is None:
        f = measure(sys.executable, ROOT, args)
        print(f"vehicle, {head} (rehearse status {f.status})")
        report(f)
        return
    other = args.against.resolve()
    python = other / ".venv" / "bin" / "python"
    if not python.exists():
        raise SystemExit(
            f"bench: --against {other}: no {python} (make its venv: python3 -m venv .venv && "
            ".venv/bin/pip install -e .)"
        )
    runs: dict[str, list[Footprint]] = {"this": [], "against": []}
    for _ in tqdm(range(args.rounds), desc="rounds", unit="round"):
        runs["this"].append(measure(sys.executable, ROOT, args))
        runs["against"].append(measure(str(python), other, args))
    print(f"vehicle, {head}, {args.rounds} rounds, alternating")
    for name, where in (("this", ROOT), ("against", other)):
        cpu = [1000 * f.cpu_per_step_s for f in runs[name]]
        peak = [f.peak_mb for f in runs[name]]
        print(
            f"  {name:8s} {str(where):40s} CPU per step median {statistics.median(cpu):6.1f} ms "
            f"({', '.join(f'{c:.1f}' for c in cpu)}); RSS peak median {statistics.median(peak):6.1f} MB"
        )
    ratios = [a.cpu_per_step_s / b.cpu_per_step_s for a, b in zip(runs["this"], runs["against"])]
    print(
        f"  CPU per step, this / against, per round: {', '.join(f'{r:.3f}' for r in ratios)}; "
        f"median {statistics.median(ratios):.3f}"
    )


if __name__ == "__main__":
    main()
