"""log.jsonl: window means, rank merging, truncation on resume."""
from __future__ import annotations

import json
import math

import pytest

from dispose.training.logbook import LogWindow, append_record, truncate_log


def test_window_means_and_merge():
    a, b = LogWindow(), LogWindow()
    a.add(1.0, {"x": 2.0}, 0.5)
    a.add(math.nan, {}, math.nan)  # a skipped step does not count
    b.add(3.0, {"x": 4.0, "y": 1.0}, 1.5)
    merged = LogWindow.merge([a, b])
    assert merged == {"loss": 2.0, "parts": {"x": 3.0, "y": 1.0}, "grad_norm": 1.0}
    assert LogWindow.merge([LogWindow()]) == {"loss": None, "parts": {}, "grad_norm": None}


def test_truncate_drops_later_and_torn_lines(tmp_path):
    path = tmp_path / "log.jsonl"
    for step in (2, 4, 6):
        append_record(path, {"kind": "train", "step": step})
    append_record(path, {"kind": "eval", "step": 4, "metrics": {}})
    with open(path, "a") as f:
        f.write('{"kind": "train", "st')  # torn by a crash
    truncate_log(path, 4)
    assert [json.loads(x)["step"] for x in path.read_text().splitlines()] == [2, 4, 4]
    truncate_log(tmp_path / "none.jsonl", 3)  # no log yet: nothing to do
    assert not (tmp_path / "none.jsonl").exists()


@pytest.mark.parametrize("line", ["", "[1, 2]", '{"kind": "train"}'])
def test_lines_without_a_step_are_dropped(tmp_path, line):
    path = tmp_path / "log.jsonl"
    path.write_text(line + "\n" + json.dumps({"step": 1}) + "\n")
    truncate_log(path, 10)
    assert path.read_text() == json.dumps({"step": 1}) + "\n"
