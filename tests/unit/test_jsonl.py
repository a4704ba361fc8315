"""shared/jsonl.py: the one JSON-lines format; a torn tail is skipped on reading and cut before the next append."""

from __future__ import annotations

import json
import math

import pytest

from corobot.shared import jsonl


def records(n, start=0):
    return [{"i": i, "text": f"record {i}", "nested": {"x": [i, i + 0.5]}} for i in range(start, start + n)]


def write(path, recs) -> bytes:
    data = "".join(json.dumps(r) + "\n" for r in recs).encode()
    path.write_bytes(data)
    return data


def test_round_trip_one_line_per_record(tmp_path):
    path = tmp_path / "sub" / "a.jsonl"
    assert jsonl.read(path) == []  # missing: nothing
    with jsonl.Appender(path) as a:
        a.append(records(1)[0])
        a.append_many(records(3, start=1))
        a.append_many([])
    assert jsonl.read(path) == records(4)
    raw = path.read_bytes()
    assert raw.endswith(b"\n") and raw.count(b"\n") == 4
    jsonl.append(path, {"i": 4})
    assert [r["i"] for r in jsonl.read(path)] == [0, 1, 2, 3, 4]


@pytest.mark.parametrize("cut", [1, 5, 17, 30])
def test_torn_mid_line_then_append_loses_and_glues_nothing(tmp_path, cut):
    """The old vehicle bug: the fragment was skipped but left, and the next append glued onto it and lost."""
    path = tmp_path / "a.jsonl"
    whole = write(path, records(5))
    last = whole.rstrip(b"\n").rsplit(b"\n", 1)[1]
    path.write_bytes(whole[: len(whole) - len(last) - 1 + cut])  # the 5th line cut after `cut` bytes
    found = jsonl.scan(path)
    assert found.records == records(4) and found.torn and found.torn_bytes == cut and found.bad_lines == []
    assert jsonl.read(path) == records(4)
    assert path.read_bytes() == whole[: len(whole) - len(last) - 1 + cut]  # reading never writes
    with jsonl.Appender(path) as a:
        assert a.cut_bytes == cut
        a.append(records(1, start=10)[0])
    with jsonl.Appender(path) as a:  # a second writer later: nothing more to cut
        a.append(records(1, start=11)[0])
        assert a.cut_bytes == 0
    found = jsonl.scan(path)
    assert found.records == records(4) + records(2, start=10)
    assert not found.torn and found.bad_lines == []
    assert all(line for line in path.read_bytes().split(b"\n")[:-1])


def test_every_possible_tear_of_the_last_line(tmp_path):
    path = tmp_path / "a.jsonl"
    whole = write(path, records(3))
    start = whole.rstrip(b"\n").rfind(b"\n") + 1
    for end in range(start, len(whole) + 1):
        path.write_bytes(whole[:end])
        jsonl.append(path, {"after": end})
        got = jsonl.read(path)
        # the last record survives only if its text is whole (only its newline missing)
        kept = records(3) if end >= len(whole) - 1 else records(2)
        assert got == kept + [{"after": end}], end
        assert jsonl.scan(path).bad_lines == [] and not jsonl.scan(path).torn


def test_a_garbage_last_line_is_cut_but_a_bad_middle_line_stays(tmp_path):
    path = tmp_path / "a.jsonl"
    base = write(path, records(2))
    path.write_bytes(base + b'{"i": 2, "te\n')  # terminated but not JSON: torn too
    assert jsonl.read(path) == records(2) and jsonl.scan(path).torn
    path.write_bytes(base + b"\x00" * 40)  # a power cut's zeros
    assert jsonl.read(path) == records(2)
    jsonl.append(path, {"i": 9})
    assert jsonl.read(path) == records(2) + [{"i": 9}]
    assert b"\x00" not in path.read_bytes()
    # a bad line in the middle is not the writer's tear: skipped, counted, left alone
    middle = base + b"not json\n" + b"[1, 2]\n" + b'{"i": 3}\n'
    path.write_bytes(middle)
    found = jsonl.scan(path)
    assert found.records == records(2) + [{"i": 3}] and found.bad_lines == [3, 4] and not found.torn
    jsonl.append(path, {"i": 4})
    assert path.read_bytes() == middle + b'{"i": 4}\n'


def test_trailing_blank_lines_and_empty_files(tmp_path):
    path = tmp_path / "a.jsonl"
    path.write_bytes(b"")
    assert jsonl.read(path) == [] and not jsonl.scan(path).torn
    path.write_bytes(b'{"i": 0}\n\n\n')
    assert jsonl.read(path) == [{"i": 0}] and not jsonl.scan(path).torn
    jsonl.append(path, {"i": 1})
    assert jsonl.read(path) == [{"i": 0}, {"i": 1}]


def test_records_must_be_objects_and_are_encoded_before_writing(tmp_path):
    path = tmp_path / "a.jsonl"
    with jsonl.Appender(path, allow_nan=False) as a:
        a.append({"i": 0})
        with pytest.raises(ValueError):
            a.append_many([{"i": 1}, {"x": math.nan}])  # nothing of the batch is written
        with pytest.raises(ValueError):
            a.append([1, 2])  # type: ignore[arg-type]
    assert jsonl.read(path) == [{"i": 0}]
    with jsonl.Appender(path) as a:  # by default NaN is written as Python's json writes it, and read back
        a.append({"x": math.nan})
    assert math.isnan(jsonl.read(path)[-1]["x"])


def test_unsynced_appender_flushes_each_line(tmp_path):
    path = tmp_path / "t.jsonl"
    a = jsonl.Appender(path, sync=False)
    a.append({"i": 0})
    assert jsonl.read(path) == [{"i": 0}]  # flushed: another reader sees it
    a.sync()
    a.close()
    a.close()
