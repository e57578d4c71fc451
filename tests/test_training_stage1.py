"""Stage I training: labels, graph-level view dropout, loss decrease, the CLI run and its saved config."""
from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np
import pytest
import torch
import yaml

from dispose.assignment.hypergraph import HypergraphConfig, build_hypergraph
from dispose.assignment.model import Stage1Config, Stage1Model, prepare_frame
from dispose.assignment.types import DUSTBIN
from dispose.cli.train import run as cli_run
from dispose.cli.train import stage1_config
from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.errors import DisposeInputError
from dispose.pipeline.learned import load_stage1
from dispose.training.stage1 import (Stage1DataConfig, Stage1TrainConfig, drop_nodes, load_cache,
                                     make_sample, save_cache,
                                     oracle_det_rows, positive_edges, rows_from_detections, stage1_loss, train_batch,
                                     view_dropout)

MODEL = replace(Stage1Config.cpu(width=32), hypergraph=HypergraphConfig(pixel_threshold=1024.0, pairwise_mode="scaled"))



pytestmark = pytest.mark.usefixtures("one_thread")

def frame(V=4, K=3, seed=0):
    return generate_frames(SceneConfig(num_people=(K, K), num_views=V, seed=seed), 1)[0]


def test_positive_edges_match_whole_tuples():
    edges = torch.tensor([[0, -1, 1], [0, 1, 1], [1, 0, -1], [0, -1, -1]])
    rows = torch.tensor([[0, -1, 1], [1, 0, 0]])
    assert positive_edges(edges, rows).tolist() == [True, False, False, False]
    assert positive_edges(edges, rows[:0]).tolist() == [False] * 4


def test_oracle_rows_are_the_simulators_tuples():
    f = frame()
    p = prepare_frame(f, MODEL)
    rows = rows_from_detections(oracle_det_rows(f), p)
    for r in rows:
        ids = {int(f.views[v].person_ids[p.det_index[v][int(r[v])]]) for v in range(4) if r[v] != DUSTBIN}
        assert len(ids) == 1 and ids.pop() >= 0
    # clean 4-view scene: every person's full tuple survives pruning
    assert positive_edges(p.graph.edges, rows[(rows != DUSTBIN).sum(1) >= 2]).sum() == ((rows != DUSTBIN).sum(1) >= 2).sum()


def test_pseudo_labels_use_the_solver_not_the_truth():
    f = frame()
    calls = []

    def fake_solver(cams, views):
        from dispose.assignment.types import Association
        calls.append(len(views))
        return Association(edges=torch.tensor([[0, 0, -1, -1]]), scores=torch.ones(1), method="fake")

    s = make_sample(f, MODEL, "pseudo", fake_solver)
    assert calls == [4]
    p = prepare_frame(f, MODEL)
    expected = rows_from_detections(torch.tensor([[0, 0, -1, -1]]), p)
    assert torch.equal(s.rows, expected)


def test_drop_nodes_equals_rebuilding_without_the_detection():
    f = frame(V=4, K=3, seed=2)
    p = prepare_frame(f, MODEL)
    g = p.graph
    v, i = 1, 1
    drop = torch.zeros(g.node_view.shape[0], dtype=torch.bool)
    drop[sum(g.num_nodes[:v]) + i] = True
    new, _ = drop_nodes(g, torch.zeros(0, 4, dtype=torch.long), drop)
    uv = [g.node_xy[g.node_view == u][:, None] for u in range(4)]
    sc = [g.node_score[g.node_view == u][:, None] for u in range(4)]
    keep = torch.arange(g.num_nodes[v]) != i
    uv[v], sc[v] = uv[v][keep], sc[v][keep]
    ref = build_hypergraph(p.cameras, uv, sc, MODEL.hypergraph)
    assert new.num_nodes == ref.num_nodes
    got = {tuple(e.tolist()): float(c) for e, c in zip(new.edges, new.cue)}
    want = {tuple(e.tolist()): float(c) for e, c in zip(ref.edges, ref.cue)}
    assert got.keys() == want.keys()
    assert all(abs(got[k] - want[k]) < 1e-9 for k in got)


def test_view_dropout_only_hits_persons_in_three_or_more_views():
    f = frame(V=4, K=3)
    s = make_sample(f, MODEL, "oracle", None)
    rng = np.random.default_rng(0)
    out = view_dropout(s, rng, 1.0, 3)
    before, after = (s.rows != DUSTBIN).sum(1), (out.rows != DUSTBIN).sum(1)
    assert torch.equal(after, torch.where(before >= 3, before - 1, before))
    assert sum(out.graph.num_nodes) == sum(s.graph.num_nodes) - int((before >= 3).sum())
    assert view_dropout(s, rng, 0.0, 3) is s


def test_cache_round_trip(tmp_path):
    cache = [make_sample(frame(V=3, K=2, seed=k), MODEL, "oracle", None) for k in range(2)]
    save_cache(tmp_path / "c.safetensors", cache, "oracle", "key")
    assert load_cache(tmp_path / "c.safetensors", "other") is None
    back, solver = load_cache(tmp_path / "c.safetensors", "key")
    assert solver == "oracle" and len(back) == 2
    for a, b in zip(cache, back):
        assert a.graph.num_nodes == b.graph.num_nodes and torch.equal(a.rows, b.rows)
        assert torch.equal(a.graph.edges, b.graph.edges) and torch.equal(a.graph.node_pose, b.graph.node_pose)


def test_training_steps_reduce_the_loss():
    torch.manual_seed(0)
    cfg = Stage1TrainConfig(model=MODEL)
    samples = [make_sample(frame(V=4, K=2, seed=k), MODEL, "oracle", None) for k in range(2)]
    tb = train_batch(samples, replace(cfg, data=replace(cfg.data, view_dropout_prob=0.0)), np.random.default_rng(0))
    tb = replace(tb, t=torch.tensor([300, 600]))
    model = Stage1Model(MODEL)
    opt = torch.optim.Adam(model.parameters(), lr=2e-3)
    losses = []
    for _ in range(25):
        opt.zero_grad()
        loss, parts = stage1_loss(model, tb, MODEL)
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert set(parts) == {"x_loss", "u_loss", "positives"}
    assert np.mean(losses[-5:]) < 0.7 * np.mean(losses[:3])


def _args(tmp_path, **kw):
    base = dict(stage="stage1", out=str(tmp_path / "run"), config=None, steps=None, seed=None, rig="random",
                resume=False, oracle_labels=False, calibration=None, detections=None, frames=None, init=None, roots=None, synthetic_share=None)
    return argparse.Namespace(**{**base, **kw})


def test_cli_config_overrides(tmp_path):
    path = tmp_path / "cfg.yaml"
    path.write_text(yaml.safe_dump({"data": {"cache_frames": 3}, "train": {"batch_size": 2}}))
    cfg = stage1_config(_args(tmp_path, config=str(path), steps=7, oracle_labels=True, rig="CMU0"))
    assert cfg.data.cache_frames == 3 and cfg.data.labels == "oracle" and cfg.data.rig == "CMU0"
    assert cfg.train.batch_size == 2 and cfg.train.max_steps == 7
    assert cfg.train.monitor == Stage1TrainConfig().train.monitor  # unspecified keys keep the run defaults
    assert stage1_config(_args(tmp_path)).data.labels == "pseudo"
    path.write_text(yaml.safe_dump({"data": {"cache_framez": 3}}))
    with pytest.raises(DisposeInputError, match="cache_framez"):
        stage1_config(_args(tmp_path, config=str(path)))
    with pytest.raises(DisposeInputError, match="Stage I only"):
        cli_run(_args(tmp_path, stage="stage2", oracle_labels=True))


def test_steps_shorten_only_a_default_warmup_and_say_so(tmp_path, capsys):
    from dispose.cli.train_config import stage2_config

    default = Stage1TrainConfig().train.optim.warmup_steps
    cfg = stage1_config(_args(tmp_path, steps=20))
    assert cfg.train.optim.warmup_steps == 2 < default
    assert f"the warmup is 2 steps (10% of the run; the default is {default}" in capsys.readouterr().out
    path = tmp_path / "warm.yaml"
    path.write_text(yaml.safe_dump({"train": {"optim": {"warmup_steps": 5}}}))
    assert stage1_config(_args(tmp_path, steps=20, config=str(path))).train.optim.warmup_steps == 5  # as given
    assert "the warmup is" not in capsys.readouterr().out
    path.write_text(yaml.safe_dump({"train": {"optim": {"warmup_steps": 50}}}))
    with pytest.warns(UserWarning, match="warmup_steps 50.*not shorter than --steps 20"):
        assert stage1_config(_args(tmp_path, steps=20, config=str(path))).train.optim.warmup_steps == 50
    with pytest.warns(UserWarning, match="never reaches its peak; set a shorter one in --config$"):
        assert stage2_config(_args(tmp_path, stage="stage2", steps=20)).train.optim.warmup_steps == 50  # kept
    with pytest.warns(UserWarning, match="training the stages one by one"):  # `train all` takes no --config
        stage2_config(_args(tmp_path, stage="all", steps=20))
    stage1_config(_args(tmp_path, stage="all", steps=20))
    assert "training the stages one by one (`train all` takes no --config) to choose it" in capsys.readouterr().out


def test_config_file_errors_are_one_line_naming_the_flag(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("train:\n  max_steps: [1, 2\n")
    for path, text in ((bad, "line"), (tmp_path / "missing.yaml", "not found"), (tmp_path, "folder")):
        with pytest.raises(DisposeInputError, match=text) as info:
            stage1_config(_args(tmp_path, config=str(path)))
        assert info.value.field == "--config" and info.value.fix and "\n" not in str(info.value)
    bad.write_text("- a\n- b\n")
    with pytest.raises(DisposeInputError, match="must be a YAML mapping"):
        stage1_config(_args(tmp_path, config=str(bad)))


def test_cli_train_records_oracle_labels_and_resumes(tmp_path, capsys):
    data = Stage1DataConfig(views=(3, 3), people=(1, 2), cache_frames=3, val_frames=1)
    cfg = {"model": {"node_features": {"d_model": 32}, "denoiser": {"node_in_dim": 32, "d_model": 32}},
           "data": {k: getattr(data, k) for k in ("views", "people", "cache_frames", "val_frames")},
           "train": {"batch_size": 2, "log_every": 1, "ckpt_every": 2, "eval_every": 2}}
    cfg["data"] = {k: list(v) if isinstance(v, tuple) else v for k, v in cfg["data"].items()}
    path = tmp_path / "cfg.yaml"
    path.write_text(yaml.safe_dump(cfg))
    args = _args(tmp_path, config=str(path), steps=2, oracle_labels=True)
    assert cli_run(args) == 0
    run = tmp_path / "run"
    saved = yaml.safe_load((run / "checkpoints" / "step_00000002" / "config.yaml").read_text())
    assert saved["data"]["labels"] == "oracle"
    assert (run / "stage1.safetensors").is_file() and (run / "loss_curves.png").is_file()
    assert load_stage1(run).cfg.denoiser.d_model == 32
    args.steps, args.resume = 3, True
    capsys.readouterr()
    assert cli_run(args) == 0
    out = capsys.readouterr().out
    assert "trained 1 new step (3 in total)" in out
    # a longer run re-fits the cosine (a warm restart at the resume step): said, with the rates
    assert "the run was set for 2 steps; its learning-rate schedule is re-fitted to 3" in out
    assert "the rate at step 2 goes from" in out
    assert (run / "checkpoints" / "step_00000003").is_dir() and (run / "stage1_data_cache.safetensors").is_file()


def test_cli_train_stage2_runs_and_exports(tmp_path):
    cfg = {"data": {"views": [3, 3], "num_people": [1, 2]}, "augment": {"num_slots": 2},
           "train": {"batch_size": 1, "log_every": 1, "ckpt_every": 1, "eval_every": 0, "plot_curves": False,
                     "device": "cpu", "optim": {"warmup_steps": 1}}}
    path = tmp_path / "cfg2.yaml"
    path.write_text(yaml.safe_dump(cfg))
    assert cli_run(_args(tmp_path, stage="stage2", config=str(path), steps=2)) == 0
    assert (tmp_path / "run" / "model.safetensors").is_file()


def test_cli_flag_and_config_errors_name_the_flag_or_key(tmp_path):
    with pytest.raises(DisposeInputError, match="unknown rig 'BAD'") as info:
        stage1_config(_args(tmp_path, rig="BAD"))
    assert info.value.field == "--rig" and "'random', 'CMU0'" in info.value.fix
    with pytest.raises(DisposeInputError, match="--seed must be >= 0") as info:
        stage1_config(_args(tmp_path, seed=-1))
    assert info.value.field == "--seed" and "--seed" in info.value.fix
    path = tmp_path / "typ.yaml"
    path.write_text('train:\n  max_steps: "ten"\n')
    with pytest.raises(DisposeInputError, match="expected an integer, got 'ten'") as info:
        stage1_config(_args(tmp_path, config=str(path), steps=2))
    assert info.value.field == "train.max_steps" and info.value.file == str(path)
    path.write_text("data:\n  rig: CMU9\n")
    with pytest.raises(DisposeInputError, match="unknown rig 'CMU9'") as info:
        stage1_config(_args(tmp_path, config=str(path), rig=None))
    assert info.value.field == "data.rig"
    path.write_text("data:\n  rig: CMU1\n")  # without --rig the config's rig stays
    assert stage1_config(_args(tmp_path, config=str(path), rig=None)).data.rig == "CMU1"


def test_cli_checks_run_folder_and_flags_before_training(tmp_path):
    step = tmp_path / "run" / "checkpoints" / "step_00000002"
    step.mkdir(parents=True)
    (step / "state.json").write_text("{}")
    with pytest.raises(DisposeInputError, match="already holds checkpoints") as info:
        cli_run(_args(tmp_path))
    assert info.value.field == "--out" and "--resume" in info.value.fix
    with pytest.raises(DisposeInputError, match="Stage I only"):  # `all` refuses before Stage I trains
        cli_run(_args(tmp_path, stage="all", out=str(tmp_path / "all"), oracle_labels=True))
    assert not (tmp_path / "all").exists()


def test_trained_text_counts_the_new_steps_of_a_resumed_run():
    from types import SimpleNamespace

    from dispose.cli.train import trained_text
    assert trained_text(SimpleNamespace(steps=40, start_step=0)) == "trained 40 steps"
    assert trained_text(SimpleNamespace(steps=60, start_step=40)) == "trained 20 new steps (60 in total)"


def test_a_ctrl_c_before_the_first_checkpoint_says_nothing_was_saved(tmp_path, monkeypatch, capsys):
    import dispose.training.stage1 as stage1_module
    from dispose.cli.main import main

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt  # e.g. while the training data is made

    monkeypatch.setattr(stage1_module, "train_stage1", interrupted)
    assert main(["train", "stage1", "--out", str(tmp_path / "r"), "--steps", "2"]) == 130
    err = capsys.readouterr().err
    assert err.startswith("\n") and "stage1 stopped before its first checkpoint, nothing was saved in" in err


def test_a_second_run_on_a_busy_folder_is_refused_before_its_data_cache(tmp_path, monkeypatch):
    """The lock was taken by the training loop only, after a data cache that can take minutes (and was written)."""
    from dispose.fileio import lock_folder, unlock
    from dispose.training import stage1 as st1
    from dispose.training.stage1 import Stage1TrainConfig, train_stage1
    built = []
    monkeypatch.setattr(st1, "build_cache", lambda *a, **k: built.append(1))
    held = lock_folder(tmp_path, "busy", "--out", "wait")
    try:
        with pytest.raises(DisposeInputError, match="another dispose train run"):
            train_stage1(Stage1TrainConfig(model=MODEL), tmp_path, progress=False)
    finally:
        unlock(held)
    assert built == [] and not (tmp_path / st1.CACHE_NAME).exists()
