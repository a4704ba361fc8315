"""Memory under a flood of bad input: the topside station and the link relay, over real Zenoh on loopback.

    python benchmarks/bench_flood.py                     # 10^5 malformed payloads per key
    python benchmarks/bench_flood.py --messages 20000 --insecure

Starts ``corobot topside`` (the topside network's hub) and ``corobot link``
(a client of the station's network, the vehicle network's hub) as separate OS
processes, exactly as a user does, then publishes seeded garbage on every key
either subscribes to (``topside/in/*`` for the station, ``vehicle/out/*`` and
``topside/out/*`` for the relay, each message kind plus a key chunk nobody
uses): random bytes, valid msgpack of the wrong shape, and fake authentication
envelopes, round-robin over the keys. It reads each process's RSS
(``/proc/<pid>/status`` VmRSS) after a warm-up of 2 % of the flood (so the
first use of every error path is not counted as growth) and again when the
process has gone idle after the flood, then stops both with SIGINT and prints,
per process: messages published to it, drops it reported, RSS before/after,
growth %, peak RSS and exit status.

With ``--insecure`` the station runs without a mission key, so garbage reaches
its decoder instead of being refused by authentication first.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

MISSION = "flood"
WARMUP_FRACTION = 0.05


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def proc_status(pid: int, field_name: str) -> float:
    """A ``/proc/<pid>/status`` field in MB (VmRSS, VmHWM)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(field_name + ":"):
            return int(line.split()[1]) / 1024.0
    raise KeyError(field_name)


def cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def wait_idle(pids: list[int], timeout_s: float = 60.0, quiet_s: float = 0.6) -> None:
    """Wait until every process used < 5 % CPU over ``quiet_s`` (it has worked through its inbox)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        before = [cpu_s(p) for p in pids]
        time.sleep(quiet_s)
        if all(cpu_s(p) - b < 0.05 * quiet_s for p, b in zip(pids, before)):
            return


def wait_for_line(path: Path, pattern: str, proc: subprocess.Popen, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists() and re.search(pattern, path.read_text()):
            return
        if proc.poll() is not None:
            raise RuntimeError(f"{proc.args[3]} exited with {proc.returncode}: {path.read_text()[-2000:]}")
        time.sleep(0.1)
    raise RuntimeError(f"{proc.args[3]} did not log {pattern!r} within {timeout_s} s: {path.read_text()[-2000:]}")


def payloads(rng: random.Random):
    """Endless seeded garbage: random bytes, msgpack of the wrong shape, fake envelopes (0xE0|sender ...)."""
    import msgpack

    shapes = [
        lambda: rng.randrange(-(2**31), 2**31),
        lambda: [rng.random() for _ in range(rng.randrange(6))],
        lambda: {"v": rng.randrange(9), "t": rng.choice(["Label", "Ack", "Nope", 7]), "x": None},
        lambda: {rng.randbytes(3).hex(): rng.randbytes(rng.randrange(40)) for _ in range(rng.randrange(4))},
        lambda: rng.randbytes(rng.randrange(1, 64)).hex(),
    ]
    while True:
        r = rng.random()
        if r < 0.4:
            yield rng.randbytes(rng.randrange(1, 300))
        elif r < 0.8:
            yield msgpack.packb(rng.choice(shapes)())
        else:
            yield bytes([0xE0 | rng.randrange(4)]) + rng.randbytes(12 + rng.randrange(200))


@dataclass
class Target:
    name: str
    proc: subprocess.Popen
    log: Path
    keys: list[tuple[str, object]] = field(default_factory=list)  # (key, session that reaches it)
    published: int = 0
    rss_before_mb: float = 0.0
    rss_after_mb: float = 0.0
    peak_mb: float = 0.0
    drops: str = ""
    exit_code: int | None = None

    @property
    def growth_pct(self) -> float:
        return 100.0 * (self.rss_after_mb - self.rss_before_mb) / self.rss_before_mb


def flood(targets: list[Target], n_per_key: int, rng: random.Random) -> None:
    gen = payloads(rng)
    keyed = [(t, key, session) for t in targets for key, session in t.keys]
    for _ in range(n_per_key):
        for t, key, session in keyed:
            session.put(key, next(gen))
            t.published += 1


def run(
    n_per_key: int = 100_000, *, seed: int = 0, insecure: bool = False, workdir: Path | None = None, echo: bool = True
) -> list[Target]:
    import zenoh

    from corobot.shared import topics
    from corobot.shared.keyfile import write_key_file
    from corobot.shared.zenoh_config import session_json5

    tmp = Path(workdir or tempfile.mkdtemp(prefix="bench-flood-"))
    tmp.mkdir(parents=True, exist_ok=True)
    topside_net, vehicle_net = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    security = ["--insecure"]
    if not insecure:
        write_key_file(tmp / "mission.key", force=True)
        security = ["--key", str(tmp / "mission.key")]
    corobot = [sys.executable, "-m", "corobot"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}

    def start(name: str, argv: list[str]) -> Target:
        log = tmp / f"{name}.err"
        proc = subprocess.Popen(
            [*corobot, *argv],
            stdout=subprocess.DEVNULL,
            stderr=log.open("w"),
            stdin=subprocess.DEVNULL,
            cwd=tmp,
            env=env,
        )
        return Target(name, proc, log)

    station = start(
        "topside",
        [
            "topside",
            "--mission",
            MISSION,
            "--data",
            str(tmp / "topside"),
            "--listen",
            topside_net,
            "--operator",
            "web",
            "--web-port",
            "0",
            "--log-level",
            "INFO",
            *security,
        ],
    )
    sessions = []
    targets = [station]
    try:
        wait_for_line(station.log, r"open http://", station.proc)
        relay = start(
            "link",
            [
                "link",
                "--mission",
                MISSION,
                "--preset",
                "lan",
                "--vehicle-listen",
                vehicle_net,
                "--topside-connect",
                topside_net,
                "--stats-file",
                str(tmp / "link-stats.json"),
                "--log-level",
                "INFO",
            ],
        )
        targets.append(relay)
        wait_for_line(relay.log, r"link \S+: up", relay.proc)
        to_topside = zenoh.open(zenoh.Config.from_json5(session_json5(connect=[topside_net])))
        to_vehicle = zenoh.open(zenoh.Config.from_json5(session_json5(connect=[vehicle_net])))
        sessions += [to_topside, to_vehicle]
        bogus = "no_such_kind"
        station.keys = [(topics.topside_in(MISSION, k), to_topside) for k in sorted(topics.VEHICLE_TO_TOPSIDE)]
        station.keys.append((f"corobot/{MISSION}/topside/in/{bogus}", to_topside))
        relay.keys = (
            [(topics.vehicle_out(MISSION, k), to_vehicle) for k in sorted(topics.VEHICLE_TO_TOPSIDE)]
            + [(topics.topside_out(MISSION, k), to_topside) for k in sorted(topics.TOPSIDE_TO_VEHICLE)]
            + [(f"corobot/{MISSION}/vehicle/out/{bogus}", to_vehicle)]
        )
        time.sleep(1.0)  # let the subscriptions propagate
        pids = [t.proc.pid for t in targets]
        flood(targets, max(1, int(n_per_key * WARMUP_FRACTION)), rng=random.Random(seed + 1))
        wait_idle(pids)
        for t in targets:
            t.rss_before_mb = proc_status(t.proc.pid, "VmRSS")
            t.published = 0
        t0 = time.monotonic()
        flood(targets, n_per_key, rng=random.Random(seed))
        flood_s = time.monotonic() - t0
        wait_idle(pids)
        for t in targets:
            t.rss_after_mb = proc_status(t.proc.pid, "VmRSS")
            t.peak_mb = proc_status(t.proc.pid, "VmHWM")
    finally:
        for s in sessions:
            s.close()
        for t in targets:
            if t.proc.poll() is None:
                t.proc.send_signal(signal.SIGINT)
        for t in targets:
            try:
                t.exit_code = t.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                t.proc.kill()
                t.exit_code = t.proc.wait()
    text = station.log.read_text()
    m = re.findall(r"telemetry=\d+ malformed=(\d+)", text)
    r = re.findall(r"refused \(authentication\): ([^\n]*)", text)
    station.drops = f"malformed={m[-1] if m else '?'}" + (f" refused: {r[-1]}" if r else "")
    if len(targets) > 1:
        m = re.findall(r"(\d+) rejected, \d+ still queued", targets[1].log.read_text())
        targets[1].drops = f"rejected={m[-1] if m else '?'}"
        try:
            stats = json.loads((tmp / "link-stats.json").read_text())
            targets[1].drops += f" inbox_dropped={stats.get('inbox_dropped', '?')}"
        except (OSError, ValueError):
            pass
    if echo:
        print(
            f"flood: {n_per_key} malformed payloads per key, seed {seed}, station "
            f"{'insecure' if insecure else 'with a mission key'}; published in {flood_s:.1f} s; logs in {tmp}"
        )
        print(
            f"{'process':8} {'keys':>4} {'messages':>9} {'RSS before':>10} {'after':>8} {'growth':>7} "
            f"{'peak':>7} {'exit':>4}  drops"
        )
        for t in targets:
            print(
                f"{t.name:8} {len(t.keys):4d} {t.published:9d} {t.rss_before_mb:8.1f}MB {t.rss_after_mb:6.1f}MB "
                f"{t.growth_pct:6.1f}% {t.peak_mb:5.1f}MB {t.exit_code:4d}  {t.drops}"
            )
    return targets


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--messages", type=int, default=100_000, help="malformed payloads per key")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--insecure", action="store_true", help="station without a mission key (garbage reaches its decoder)"
    )
    p.add_argument("--out", type=Path, default=None, help="working folder (default: a new temporary one)")
    args = p.parse_args()
    targets = run(args.messages, seed=args.seed, insecure=args.insecure, workdir=args.out)
    return 0 if all(t.exit_code in (0, 130) for t in targets) else 1


if __name__ == "__main__":
    sys.exit(main())
