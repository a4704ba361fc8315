"""SIGINT and SIGTERM end a process within a second at any time, even while it still waits to start.

Each process is started as a user starts it, pointed at something that is not there (an autopilot on a free
UDP port, a Zenoh hub on a closed TCP port, all on 127.0.0.1), so it sits in its start-up wait; once it logs
that it is waiting, the signal is sent and the process must be gone within 1.5 s, with status 0 or 130 and
no traceback. Before the waits polled the stop event, the vehicle sat out its 30 s autopilot timeout.
"""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("zenoh")

EXIT_WITHIN_S = 1.5
START_TIMEOUT_S = 60.0  # generous: the machine may be busy importing numpy, zenoh and scikit-learn


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_and_signal(argv: list[str], waiting_line: str, sig: int, tmp_path: Path) -> tuple[int, float, str]:
    """Start ``corobot argv``, wait for ``waiting_line`` in its stderr, send ``sig``; (status, seconds, stderr)."""
    err_path = tmp_path / "stderr.txt"
    with err_path.open("w") as err:
        proc = subprocess.Popen(
            [sys.executable, "-m", "corobot", *argv],
            stdout=subprocess.DEVNULL,
            stderr=err,
            stdin=subprocess.DEVNULL,
            cwd=tmp_path,
        )
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        while waiting_line not in err_path.read_text():
            assert proc.poll() is None, f"exited early with {proc.returncode}: {err_path.read_text()}"
            assert time.monotonic() < deadline, f"never logged {waiting_line!r}: {err_path.read_text()}"
            time.sleep(0.05)
        time.sleep(0.3)  # well inside the wait
        t0 = time.monotonic()
        proc.send_signal(sig)
        try:
            code = proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pytest.fail(f"still running 10 s after the signal: {err_path.read_text()}")
        return code, time.monotonic() - t0, err_path.read_text()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def check(code: int, took_s: float, stderr: str) -> None:
    assert code in (0, 130), stderr
    assert took_s < EXIT_WITHIN_S, f"took {took_s:.2f} s to stop: {stderr}"
    assert "Traceback" not in stderr, stderr


SIGNALS = pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])


def vehicle_argv(tmp_path: Path, *zenoh: str) -> list[str]:
    return [
        "vehicle",
        "--area",
        "9x9",
        "--cell-size-m",
        "2",
        "--insecure",
        "--data",
        str(tmp_path / "v"),
        "--mavlink",
        f"udpin:127.0.0.1:{free_port(socket.SOCK_DGRAM)}",
        *zenoh,
    ]


@SIGNALS
def test_vehicle_waiting_for_its_autopilot_stops_at_once(tmp_path, sig):
    argv = vehicle_argv(tmp_path, "--listen", f"tcp/127.0.0.1:{free_port()}")
    check(*start_and_signal(argv, "for the autopilot on", sig, tmp_path))


@SIGNALS
def test_vehicle_waiting_for_its_zenoh_hub_stops_at_once(tmp_path, sig):
    argv = vehicle_argv(tmp_path, "--connect", f"tcp/127.0.0.1:{free_port()}")
    check(*start_and_signal(argv, "for a Zenoh hub at", sig, tmp_path))


@SIGNALS
def test_link_waiting_for_its_hubs_stops_at_once(tmp_path, sig):
    argv = [
        "link",
        "--vehicle-connect",
        f"tcp/127.0.0.1:{free_port()}",
        "--topside-connect",
        f"tcp/127.0.0.1:{free_port()}",
        "--data",
        str(tmp_path / "link"),
    ]
    check(*start_and_signal(argv, "for a Zenoh hub at", sig, tmp_path))


@SIGNALS
def test_topside_waiting_for_its_zenoh_hub_stops_at_once(tmp_path, sig):
    argv = [
        "topside",
        "--operator",
        "web",
        "--web-port",
        "0",
        "--insecure",
        "--data",
        str(tmp_path / "t"),
        "--connect",
        f"tcp/127.0.0.1:{free_port()}",
    ]
    check(*start_and_signal(argv, "for a Zenoh hub at", sig, tmp_path))


@SIGNALS
def test_sim_waiting_for_the_vehicle_hub_stops_at_once(tmp_path, sig):
    argv = [
        "sim",
        "--world",
        "voronoi:1",
        "--connect",
        f"tcp/127.0.0.1:{free_port()}",
        "--mavlink",
        f"udpout:127.0.0.1:{free_port(socket.SOCK_DGRAM)}",
    ]
    check(*start_and_signal(argv, "for a Zenoh hub at", sig, tmp_path))


@SIGNALS
def test_command_waiting_for_its_hub_stops_cleanly(tmp_path, sig):
    """It used to die by SIGTERM, and abort on SIGINT ("FATAL: exception not rethrown", status -6)."""
    argv = ["command", "--insecure", "--log-level", "INFO", "--connect", f"tcp/127.0.0.1:{free_port()}", "start"]
    code, took_s, stderr = start_and_signal(argv, "for a Zenoh hub at", sig, tmp_path)
    check(code, took_s, stderr)
    assert "FATAL" not in stderr, stderr


@pytest.mark.parametrize(
    "sig, statuses", [(signal.SIGINT, (0, 130)), (signal.SIGTERM, (0, 143))], ids=["SIGINT", "SIGTERM"]
)
def test_a_signal_while_the_process_still_imports_is_a_clean_exit(tmp_path, sig, statuses):
    """Before the command installs its handlers (here: numpy is loaded, the command's modules are still being
    imported) a signal ends it with one line and status 130 (SIGINT) or 143 (SIGTERM), never a traceback."""
    argv = vehicle_argv(tmp_path, "--listen", f"tcp/127.0.0.1:{free_port()}")
    proc = subprocess.Popen(
        [sys.executable, "-m", "corobot", *argv],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
        cwd=tmp_path,
        text=True,
    )
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        while "_multiarray_umath" not in Path(f"/proc/{proc.pid}/maps").read_text():
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.005)
        proc.send_signal(sig)
        _, stderr = proc.communicate(timeout=15)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode in statuses, stderr
    assert "Traceback" not in stderr, stderr
