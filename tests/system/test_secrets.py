"""Secrets stay out of command lines and logs: a rehearsal with the web console, as a user runs it.

While `corobot rehearse --operator web` runs, every child's /proc/PID/cmdline is
read as another local user could: neither the mission key, nor the MAVLink
signing key, nor the console's token may be there. Afterwards no log file in
the mission folder holds the token, and every log file and process console is
mode 0600.
"""

from __future__ import annotations

import os
import re
import stat
import subprocess
import time
from pathlib import Path

from tests.harness.rehearsal import rehearse_argv


def children_cmdlines(pid: int) -> dict[int, str]:
    """The command lines of ``pid``'s descendants, as /proc shows them to anyone."""
    found: dict[int, str] = {}
    frontier = [pid]
    while frontier:
        parent = frontier.pop()
        try:
            kids = Path(f"/proc/{parent}/task/{parent}/children").read_text().split()
        except OSError:
            continue
        for kid in map(int, kids):
            try:
                found[kid] = Path(f"/proc/{kid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue
            frontier.append(kid)
    return found


def test_no_secret_on_any_command_line_or_in_any_log(tmp_path):
    out = tmp_path / "mission"
    proc = subprocess.Popen(
        rehearse_argv(
            out,
            no_progress=True,
            steps=15,
            preset="lan",
            time_scale=20,
            observation="oracle",
            operator="web",
            web_port=0,
        ),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    seen: dict[int, str] = {}
    try:
        deadline = time.monotonic() + 120
        while proc.poll() is None and time.monotonic() < deadline:
            # a process just forked, or exited (a zombie), shows an empty command line: keep what it showed
            seen.update({pid: line for pid, line in children_cmdlines(proc.pid).items() if line.strip()})
            time.sleep(0.2)
        output, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, output
    names = " ".join(seen.values())
    assert " vehicle " in names and " sim " in names and " topside " in names, seen  # we did see them
    mission_key = (out / "mission.key").read_text().strip()
    signing_key = (out / "mavlink-signing.key").read_text().strip()
    match = re.search(r"\?token=([A-Za-z0-9._~+/=%-]+)", output)
    assert match, output  # rehearse printed the login link on its own console
    token = match.group(1)
    for pid, line in seen.items():
        for name, secret in (("mission key", mission_key), ("signing key", signing_key), ("web token", token)):
            assert secret not in line, f"the {name} is on the command line of {pid}: {line}"
    logs = list(out.rglob("*.log")) + list(out.glob("*.out"))
    assert any(p.name == "topside.log" for p in logs), logs
    for path in logs:
        assert token not in path.read_text(errors="replace") or path.suffix == ".out", f"token in {path}"
        assert stat.S_IMODE(path.stat().st_mode) & 0o077 == 0, f"{path} is mode {path.stat().st_mode:o}"
    assert token not in (out / "commands.txt").read_text()
    from mcap.reader import make_reader

    records = list(out.rglob("*.mcap"))
    assert records, "the mission was recorded"
    for path in records:  # the log channel of the mission record holds no token either
        with path.open("rb") as f:
            for _schema, channel, message in make_reader(f).iter_messages():
                assert token.encode() not in message.data, f"token in {path} on {channel.topic}"
    assert os.stat(out / "mavlink-signing.key").st_mode & 0o077 == 0
