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


@pytest.mark.skipif(not __import__("os").path.exists("/proc/self/status"), reason="reads Linux's /proc")
def test_peak_memory_units_and_platforms_without_resource(monkeypatch):
    import subprocess
    import sys

    import dispose.bench.timing as timing
    # Linux reports KiB: the figure must agree with /proc's peak (VmHWM, kB) to within what ran in between
    hwm_kib = next(int(line.split()[1]) for line in open("/proc/self/status") if line.startswith("VmHWM:"))
    assert abs(timing.peak_rss_mib() - hwm_kib / 1024) < 64
    assert timing.children_peak_rss_mib() is not None
    monkeypatch.setattr(timing, "MAXRSS_BYTES_PER_UNIT", 1)  # macOS reports bytes
    assert timing.peak_rss_mib() < 1
    monkeypatch.setattr(timing, "resource", None)  # Windows has no resource module
    assert timing.peak_rss_mib() is None and timing.children_peak_rss_mib() is None
    code = "import sys; sys.modules['resource'] = None; import dispose.bench.timing as t; print(t.peak_rss_mib())"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert (done.returncode, done.stdout.strip()) == (0, "None"), done.stderr


def test_bench_sinkhorn_quick_writes_json(tmp_path, capsys):
    out = tmp_path / "b.json"
    assert main(["bench", "sinkhorn", "--quick", "--threads", "1", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    row = doc["rows"][0]
    assert row["bench"] == "sinkhorn" and row["V"] == 5 and row["dense_entries"] == 11 ** 5
    assert row["sparse_mib"] < row["dense_mib"]
    meta = doc["meta"]
    assert meta["torch_threads"] == 1 and meta["quick"] is True  # a smoke run says so
    assert meta["command"] == f"dispose bench sinkhorn --quick --threads 1 --json {out}"
    assert meta["dispose"] and meta["torch"] and meta["time"]
    assert "speedup" in capsys.readouterr().out


def test_stage1_bench_has_real_shelf_rows(monkeypatch):
    """`dispose bench stage1` adds Stage I rows on Shelf's real frames (here stood in by 3 synthetic
    frames) for every precision and both batch sizes; none without the data."""
    import dispose.bench.stage1_model as sm
    from dispose.data.synthetic import SceneConfig, generate_frames
    from dispose.pipeline.learned import load_stage1
    frames = generate_frames(SceneConfig(num_people=(2, 2), num_views=5, seed=0), 3)
    monkeypatch.setattr(sm, "REPEATS", 1)
    monkeypatch.setattr(sm, "SHELF_BATCH", 2)
    models = {"float32": load_stage1(), "bfloat16": load_stage1(precision="bfloat16")}
    monkeypatch.setattr(sm, "shelf_test_frames", lambda: frames)
    rows = sm._shelf_rows(models, quick=False)
    assert [(r["precision"], r["batch"]) for r in rows] == [("float32", 1), ("float32", 2), ("bfloat16", 1),
                                                            ("bfloat16", 2)]
    assert all(r["data"] == "shelf" and r["frames"] == 3 and r["total_ms"] > 0 for r in rows)
    monkeypatch.setattr(sm, "shelf_test_frames", lambda: None)
    assert sm._shelf_rows(models, quick=False) == []
