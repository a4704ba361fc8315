"""Idle and slow clients against the operator console: ``python benchmarks/bench_console_slowloris.py``.

Starts a station with the web console in a process of its own
(tests/integration/console_station.py: the real StationCore, Store and page),
opens ``--idle`` connections that never finish a request (each sends half a
header block) and keeps that many open for the whole run (every ``--reopen-s`` it
reopens those the server closed, as slowloris tools do), while a real client polls
``/api/state`` every 0.25 s on a fresh connection and labels every image the
station asks about. Prints: the real client's latency (median, p99, max; a
request that fails counts as its timeout), requests that failed, whether the
station stayed up, label requests and labels stored against those sent, and the
server's counters. Exit 1 if the targets (served < 1 s throughout, alive,
nothing lost) are missed.
"""

from __future__ import annotations

import argparse
import json
import selectors
import socket
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.integration import console_station as cs  # noqa: E402


class Attacker(threading.Thread):
    """Holds ``n`` unfinished requests open; every ``reopen_s`` reopens those the server closed."""

    def __init__(self, url: str, n: int, reopen_s: float) -> None:
        super().__init__(daemon=True)
        self.reopen_s = reopen_s
        self.addr = cs.host_port(url)
        self.n = n
        self.sel = selectors.DefaultSelector()
        self.stop = threading.Event()
        self.opened = 0
        self.closed_by_server = 0
        self.connect_failures = 0

    def _open(self) -> None:
        try:
            s = socket.create_connection(self.addr, timeout=2)
            s.sendall(b"GET /api/state HTTP/1.1\r\nHost: 127.0.0.1\r\n")
        except OSError:
            self.connect_failures += 1
            return
        s.setblocking(False)
        self.sel.register(s, selectors.EVENT_READ)
        self.opened += 1

    def run(self) -> None:
        for _ in range(self.n):
            self._open()
        next_sweep = time.monotonic() + self.reopen_s
        while not self.stop.is_set():
            for key, _ in self.sel.select(0.1):
                s = key.fileobj
                try:
                    data = s.recv(4096)
                except OSError:
                    data = b""
                if not data:
                    self.sel.unregister(s)
                    s.close()
                    self.closed_by_server += 1
            if time.monotonic() >= next_sweep:  # as slowloris tools do: reopen what was closed, each sweep
                next_sweep = time.monotonic() + self.reopen_s
                for _ in range(max(0, self.n - len(self.sel.get_map()))):
                    self._open()
        for key in list(self.sel.get_map().values()):
            key.fileobj.close()

    @property
    def holding(self) -> int:
        return len(self.sel.get_map())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--idle", type=int, default=2000, help="idle connections held open (default 2000)")
    p.add_argument("--requests", type=int, default=20, help="label requests the station gets (default 20)")
    p.add_argument("--every-s", type=float, default=1.0, help="one label request every S (default 1)")
    p.add_argument("--nofile", type=int, default=0, help="the station's soft RLIMIT_NOFILE (default: unchanged)")
    p.add_argument(
        "--reopen-s", type=float, default=0.5, help="the attacker reopens closed connections every S (default 0.5)"
    )
    p.add_argument("--timeout-s", type=float, default=5.0, help="the real client's timeout (default 5)")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        proc, info = cs.start(
            Path(tmp) / "data", nofile=args.nofile, requests=args.requests, every_s=args.every_s, linger_s=10.0
        )
        attacker = Attacker(info["url"], args.idle, args.reopen_s)
        attacker.start()
        while attacker.opened < args.idle and attacker.is_alive():
            time.sleep(0.05)
        latencies, failures, labelled, errors = [], 0, set(), []
        held = []
        try:
            while proc.poll() is None and len(labelled) < args.requests:  # then the station stops serving
                held.append(attacker.holding)
                try:
                    status, body, sec = cs.real_request(
                        info["url"], info["token"], "GET", "/api/state", timeout_s=args.timeout_s
                    )
                    latencies.append(sec)
                    if status != 200:
                        failures += 1
                        continue
                    for item in json.loads(body)["pending"]:
                        status, _, sec = cs.real_request(
                            info["url"],
                            info["token"],
                            "POST",
                            "/api/label",
                            {"image_id": item["image_id"], "interesting": True},
                            timeout_s=args.timeout_s,
                        )
                        latencies.append(sec)
                        if status == 200:
                            labelled.add(item["image_id"])
                        else:
                            failures += 1
                except OSError as exc:
                    failures += 1
                    latencies.append(args.timeout_s)
                    errors.append(f"{type(exc).__name__}: {exc}")
                time.sleep(0.25)
            out, err = proc.communicate(timeout=30)
        finally:
            attacker.stop.set()
            attacker.join(10)
            if proc.poll() is None:
                proc.kill()
                out, err = proc.communicate()
    alive = proc.returncode == 0
    result = json.loads(out.strip().splitlines()[-1]) if alive and out.strip() else {}
    lat = sorted(latencies) or [float("nan")]
    p99 = lat[min(len(lat) - 1, int(0.99 * len(lat)))]
    print(
        f"idle connections held open: {args.idle} (median held during the run {statistics.median(held or [0]):.0f}; "
        f"reopened after the server closed them: {attacker.closed_by_server}; connect failures "
        f"{attacker.connect_failures})"
    )
    print(
        f"station max connections (descriptor budget): {info.get('max_connections')}; station soft "
        f"RLIMIT_NOFILE: {args.nofile or 'unchanged'}"
    )
    print(
        f"real client: {len(latencies)} requests, latency median {statistics.median(lat) * 1000:.1f} ms, "
        f"p99 {p99 * 1000:.1f} ms, max {lat[-1] * 1000:.1f} ms; failed {failures}"
    )
    if errors:
        print(f"real client errors: {sorted(set(errors))}")
    print(f"station alive to the end: {alive} (exit {proc.returncode})")
    print(
        f"label requests stored {result.get('requests_stored')} of {args.requests}, thumbnails on disk "
        f"{result.get('images_on_disk')}, labels stored {result.get('labels_stored')} of {len(labelled)} posted"
    )
    print(f"server counters: {json.dumps(result.get('server', {}), sort_keys=True)}")
    tracebacks = err.count("Traceback")
    print(f"tracebacks in the station's stderr: {tracebacks}")
    ok = (
        alive
        and failures == 0
        and lat[-1] < 1.0
        and result.get("requests_stored") == args.requests
        and result.get("images_on_disk") == args.requests
        and result.get("labels_stored") == len(labelled) == args.requests
        and tracebacks == 0
    )
    print("targets met" if ok else "TARGETS MISSED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
