"""The solver registry and the benchmark plumbing (smoke tests: no timing assertions)."""
from __future__ import annotations

import json

import pytest

from dispose.bench.timing import peak_rss_mib, time_call
from dispose.cli.main import main
from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.errors import DisposeInputError
from dispose.solvers.registry import SOLVER_NAMES, make_solver


def test_every_registered_solver_associates_a_scene():
    f = generate_frames(SceneConfig(num_people=(2, 2), num_views=4, seed=5), 1)[0]
    for name in SOLVER_NAMES:
        assoc = make_solver(name)(f.cameras, f.views)
        assert assoc.num_views == 4 and assoc.num_people == 2
    with pytest.raises(DisposeInputError, match="unknown solver"):
        make_solver("hungarian")


def test_time_call_and_memory():
    calls = []
    t = time_call(lambda: calls.append(1), repeats=3, warmup=2)
    assert len(calls) == 5 and t["repeats"] == 3 and t["min_ms"] <= t["median_ms"]
    assert peak_rss_mib() > 10


def test_bench_sinkhorn_quick_writes_json(tmp_path, capsys):
    out = tmp_path / "b.json"
    assert main(["bench", "sinkhorn", "--quick", "--threads", "1", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    row = doc["rows"][0]
    assert row["bench"] == "sinkhorn" and row["V"] == 5 and row["dense_entries"] == 11 ** 5
    assert row["sparse_mib"] < row["dense_mib"]
    assert doc["meta"]["threads"] == 1
    assert "speedup" in capsys.readouterr().out
