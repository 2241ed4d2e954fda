"""gcs.eventlog: one JSON object per line, flushed per event, appended across restarts."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gcs.eventlog import EventLog, read_events
from tests.test_bus import event


def test_each_event_is_one_flushed_line_and_a_reopened_log_appends(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "events.jsonl"
    with EventLog(path) as log:
        log.write(event(1))
        # flushed: another reader sees it before close
        assert [json.loads(x)["t_s"] for x in path.read_text().splitlines()] == [1.0]
        log.write(event(2))
    with EventLog(path) as log:  # a restarted service continues the same file
        log.write(event(3))
    lines = path.read_text().splitlines()
    assert [json.loads(x)["schema"] for x in lines] == ["frftc.event/1"] * 3
    assert [e.t_s for e in read_events(path)] == [1.0, 2.0, 3.0]
    first = read_events(path)[0]
    assert first == event(1).model_copy(update={"unix_time_s": first.unix_time_s})


def test_closed_log_refuses_writes_and_close_is_idempotent(tmp_path: Path) -> None:
    log = EventLog(tmp_path / "e.jsonl")
    log.close()
    log.close()
    assert log.closed
    with pytest.raises(ValueError, match="is closed"):
        log.write(event(1))


def test_a_torn_last_line_is_skipped_a_bad_middle_line_is_an_error(tmp_path: Path) -> None:
    path = tmp_path / "e.jsonl"
    with EventLog(path) as log:
        log.write(event(1))
    with path.open("a") as f:
        f.write('{"schema": "frftc.event/1", "t_')  # the process died mid-write
    assert [e.t_s for e in read_events(path)] == [1.0]
    with path.open("a") as f:
        f.write("\n" + event(2).to_json().decode() + "\n")
    with pytest.raises(ValueError, match=r"e\.jsonl:2: payload: bad JSON"):
        read_events(path)
