"""`torchrun ... -m dispose.cli.main train`: the documented multi-process route, end to end (2 gloo CPU ranks)."""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from dispose.training.distributed import Shard, rank_rng
from dispose.training.stage2 import PseudoLabelSource
from test_training_recording import STAGE2_CFG, _args, _config_file, _recording


def _torchrun(*argv, cwd):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "dispose.cli.main", *argv]
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


@pytest.mark.slow
def test_train_stage2_under_torchrun_trains_once_and_speaks_once(tmp_path):
    calib, dets = _recording(tmp_path, frames=3)
    cfg = _config_file(tmp_path, STAGE2_CFG, "c2.yaml")
    res = _torchrun("train", "stage2", "--out", "run", "--config", cfg, "--calibration", str(calib),
                    "--detections", str(dets), "--steps", "2", cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.count("stage2: trained 2 steps") == 1  # rank 0 only
    assert (tmp_path / "run" / "model.safetensors").is_file()
    assert sorted(p.name for p in (tmp_path / "run" / "checkpoints").iterdir()) == ["latest", "step_00000001",
                                                                                  "step_00000002"]
    bad = _torchrun("train", "stage2", "--out", "run2", "--steps", "ten", cwd=tmp_path)
    assert bad.returncode != 0 and bad.stderr.count("invalid int value: 'ten'") == 1


def test_ranks_draw_their_own_samples_and_one_process_is_unchanged(tmp_path):
    calib, dets = _recording(tmp_path, frames=4)
    from dispose.cli.train import stage2_config
    source = PseudoLabelSource(stage2_config(_args(tmp_path, stage="stage2", calibration=str(calib),
                                                   detections=str(dets))))

    def draw(shard):
        return source(0, np.random.default_rng(7), shard)[0].roots
    one = draw(None)
    assert np.array_equal(one, draw(Shard(0, 1, 1)))  # one process: the same stream as without a shard
    r0, r1 = draw(Shard(0, 2, 1)), draw(Shard(1, 2, 1))
    assert np.array_equal(r0, draw(Shard(0, 2, 1)))  # reproducible per rank
    assert r0.shape != r1.shape or not np.array_equal(r0, r1)  # the ranks train on different samples
    rng = np.random.default_rng(3)
    assert rank_rng(rng, None) is rng and rank_rng(rng, Shard(0, 1, 4)) is rng


def test_a_quiet_rank_waits_before_failing_so_rank_0_can_report(monkeypatch):
    """torchrun stops every rank when one fails: a rank > 0 failing first could cut rank 0 off before its message."""
    import dispose.cli.main as cli
    slept = []
    monkeypatch.setattr(cli.time, "sleep", slept.append)
    monkeypatch.setenv("RANK", "1")
    with pytest.raises(SystemExit):
        cli.main(["train", "stage2", "--out", "x", "--steps", "ten"])
    assert slept == [cli.QUIET_RANK_ERROR_DELAY_S]
    monkeypatch.setenv("RANK", "0")
    slept.clear()
    with pytest.raises(SystemExit):
        cli.main(["train", "stage2", "--out", "x", "--steps", "ten"])
    assert slept == []  # rank 0 reports and exits at once
