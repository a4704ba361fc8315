"""The modem transcript (link/transcript.py): records written and read back, the size bound, and the
reader's print-out; bad lines are skipped, never raised."""

from __future__ import annotations

import json
from datetime import datetime, timezone

import pytest

from corobot.link.transcript import Transcript, read_transcript, record, render

WALL = datetime(2026, 12, 20, 15, 0, 0, 123456, tzinfo=timezone.utc)


def test_every_chunk_round_trips_with_its_direction_and_times(tmp_path):
    path = tmp_path / "t.jsonl"
    t = Transcript(path, "vehicle")
    chunks = [
        ("tx", b"$CCTXD,1,0,0,48656c6c6f*1F\r\n", 1.5),
        ("rx", b"$CACYC,0,1,0,0,1,1*5B\r\n", 2.25),
        ("rx", bytes(range(256)), 3.0),
        ("tx", b"\x00\x01\xff", 4.125),
    ]
    for d, data, ts in chunks:
        t.add(d, data, ts, WALL)
    t.add("tx", b"", 5.0, WALL)  # nothing passed: nothing recorded
    t.close()
    back = list(read_transcript(path))
    assert [(r["dir"], r["data"], r["t_s"]) for r in back] == chunks
    assert all(r["side"] == "vehicle" and r["utc"] == "2026-12-20T15:00:00.123456Z" for r in back)
    assert t.counters == {"records": 4, "tx_bytes": 28 + 3, "rx_bytes": 23 + 256, "rotations": 0, "errors": 0}


def test_the_file_is_bounded_by_rotating_once(tmp_path):
    path = tmp_path / "t.jsonl"
    t = Transcript(path, "topside", max_bytes=2048)
    for i in range(100):
        t.add("rx", bytes([i]) * 40, float(i), WALL)
    t.close()
    old = list(read_transcript(path.with_name("t.jsonl.1")))
    new = list(read_transcript(path))
    assert path.stat().st_size <= 2048 and path.with_name("t.jsonl.1").stat().st_size <= 2048
    assert t.counters["rotations"] >= 2 and t.counters["records"] == 100
    assert new[-1]["t_s"] == 99.0 and old[-1]["t_s"] + 1 == new[0]["t_s"]  # nothing lost between the two


def test_a_torn_or_foreign_line_is_skipped_and_counted(tmp_path):
    path = tmp_path / "t.jsonl"
    good = json.dumps(record("vehicle", "tx", b"ab", 1.0, WALL))
    path.write_text(
        "\n".join(
            [
                good,
                "{not json",
                json.dumps({"dir": "sideways", "hex": ""}),
                json.dumps({**json.loads(good), "n": 5}),
                good[:20],
            ]
        )
        + "\n"
    )
    bad: list = []
    assert [r["data"] for r in read_transcript(path, bad)] == [b"ab"]
    assert [i for i, _ in bad] == [2, 3, 4, 5]


def test_render_shows_the_direction_and_escapes_the_bytes():
    tx = record("vehicle", "tx", b"$CCCYC\r\n\x00\\", 12.3456, WALL)
    rx = record("topside", "rx", b"\x01\x02", 0.5, WALL)
    assert render(tx) == "      12.346 s  2026-12-20T15:00:00.123456Z  vehicle >   10 B  $CCCYC\\r\\n\\x00\\\\"
    assert render(rx, hex_dump=True).endswith("topside <    2 B  01 02")
    with pytest.raises(ValueError):
        record("vehicle", "up", b"x", 0.0, WALL)


def test_an_unwritable_transcript_is_counted_not_raised(tmp_path):
    (tmp_path / "blocker").write_text("x")
    t = Transcript(tmp_path / "blocker" / "t.jsonl", "vehicle")
    t.add("tx", b"abc", 1.0, WALL)
    assert t.counters["errors"] == 1 and t.counters["records"] == 1


def test_the_sink_gets_every_record(tmp_path):
    got = []
    t = Transcript(tmp_path / "t.jsonl", "vehicle", sink=lambda name, rec: got.append((name, rec["dir"], rec["hex"])))
    t.add("tx", b"\x10", 1.0, WALL)
    t.add("rx", b"\x20", 2.0, WALL)
    assert got == [("modem", "tx", "10"), ("modem", "rx", "20")]


def test_the_reader_command_prints_a_transcript(tmp_path, capsys):
    from corobot.cli import main

    t = Transcript(tmp_path / "t.jsonl", "vehicle")
    t.add("tx", b"AT+SBDIX\r", 1.0, WALL)
    t.add("rx", b"OK\r\n", 2.0, WALL)
    t.close()
    assert main(["modem-transcript", str(tmp_path / "t.jsonl"), "--dir", "rx"]) == 0
    assert capsys.readouterr().out.splitlines() == [
        "       2.000 s  2026-12-20T15:00:00.123456Z  vehicle <    4 B  OK\\r\\n"
    ]
    assert main(["modem-transcript", str(tmp_path / "missing.jsonl")]) == 2
    assert "FILE" in capsys.readouterr().err
