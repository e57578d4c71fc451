"""Learned methods: `dispose predict --method dispose-stage1` out of the box, checkpoint forms, Stage II error."""
from __future__ import annotations

import numpy as np
import pytest

from coco_helpers import predict_from_coco_folder

from dispose.data.synthetic import SceneConfig, generate_frames
from dispose.errors import DisposeInputError
from dispose.pipeline.learned import make_learned_method, resolve_checkpoint
from dispose.pipeline.methods import make_method
from dispose.pipeline.output import read_predictions


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.mark.parametrize("views,precision", [(5, "float32"), (7, "float32"), (5, "bfloat16")])
def test_predict_with_the_shipped_stage1_on_a_random_rig(tmp_path, views, precision):
    frames = generate_frames(SceneConfig(num_people=(2, 2), num_views=views, rig="random", seed=views), 2)
    assert predict_from_coco_folder(tmp_path, frames, "dispose-stage1", ("--precision", precision)) == 0
    out = tmp_path / "poses.json"
    for f, p in zip(frames, read_predictions(out)):
        assert p.poses.shape[0] >= 1
        d = np.linalg.norm(p.poses[:, None, 2] - f.gt.poses[None, :, 2], axis=-1)
        assert (d.min(0) < 150).all()  # every person is found


def test_method_matches_make_method():
    f = generate_frames(SceneConfig(num_people=(3, 3), num_views=5, seed=0), 1)[0]
    a = make_method("dispose-stage1")(f)
    b = make_learned_method("dispose-stage1")(f)
    assert np.array_equal(a.edges, b.edges) and np.allclose(a.poses, b.poses)


def test_dispose_runs_both_stages_and_keeps_stage1_association():
    f = generate_frames(SceneConfig(num_people=(2, 2), num_views=5, seed=1), 1)[0]
    first = make_learned_method("dispose-stage1")(f)
    p = make_learned_method("dispose")(f)
    assert p.poses.shape == first.poses.shape and np.isfinite(p.poses).all()
    assert np.array_equal(p.edges, first.edges)
    d = np.linalg.norm(p.poses[:, None, 2] - f.gt.poses[None, :, 2], axis=-1)
    assert (d.min(0) < 150).all()


def test_batched_dispose_equals_per_frame():
    frames = generate_frames(SceneConfig(num_people=(2, 3), num_views=5, seed=4), 2)
    m = make_learned_method("dispose")
    for f, b in zip(frames, m.predict_batch(frames)):
        a = m(f)
        assert np.array_equal(a.edges, b.edges) and np.allclose(a.poses, b.poses, atol=1e-2)


def test_batched_stage1_equals_per_frame():
    frames = generate_frames(SceneConfig(num_people=(2, 3), num_views=5, seed=2), 3)
    m = make_learned_method("dispose-stage1")
    batched = m.predict_batch(frames)
    for f, b in zip(frames, batched):
        a = m(f)
        assert np.array_equal(a.edges, b.edges)
        assert np.allclose(a.poses, b.poses, atol=1e-3)


def test_bad_checkpoint_paths(tmp_path):
    with pytest.raises(DisposeInputError, match="no Stage I checkpoint"):
        resolve_checkpoint(tmp_path)
    (tmp_path / "w.safetensors").write_bytes(b"")
    with pytest.raises(DisposeInputError, match="the file is damaged"):  # said first, whatever lies beside it
        resolve_checkpoint(tmp_path / "w.safetensors")
    import safetensors.torch
    import torch
    safetensors.torch.save_file({"x": torch.zeros(2)}, str(tmp_path / "w.safetensors"))
    with pytest.raises(DisposeInputError, match="no config YAML"):
        resolve_checkpoint(tmp_path / "w.safetensors")
    with pytest.raises(DisposeInputError, match="no such file or folder") as e:
        resolve_checkpoint(tmp_path / "nothere", flag="--init")
    assert e.value.field == "--init"


def _exported_stage2(tmp_path, scale: float):
    """The shipped Stage II model with its offset heads scaled by ``scale``, exported to ``tmp_path``."""
    import torch

    from dispose.regression.model import load_stage2
    from dispose.training.checkpoint import export_weights
    model = load_stage2()
    with torch.no_grad():
        for name, p in model.named_parameters():
            if "offset" in name:
                p.mul_(scale)
    return export_weights(model, model.cfg, tmp_path / "mine.safetensors"), model


@pytest.mark.parametrize("method", ["dispose", "mvpose+stage2"])
def test_stage2_checkpoint_is_the_one_used(tmp_path, method):
    path, model = _exported_stage2(tmp_path, 0.0)
    m = make_method(method, stage2_checkpoint=path)
    for k, v in model.state_dict().items():
        assert np.array_equal(m.refiner.model.state_dict()[k].numpy(), v.numpy()), k
    f = generate_frames(SceneConfig(num_people=(2, 2), num_views=5, seed=1), 1)[0]
    assert not np.allclose(m(f).poses, make_method(method)(f).poses)  # not the shipped one


def test_dispose_predict_takes_a_stage2_checkpoint(tmp_path):
    path, _ = _exported_stage2(tmp_path, 0.5)
    frames = generate_frames(SceneConfig(num_people=(2, 2), num_views=5, seed=3), 1)
    assert predict_from_coco_folder(tmp_path, frames, "dispose", ("--stage2-checkpoint", str(path))) == 0
    assert read_predictions(tmp_path / "poses.json")[0].poses.shape[0] >= 1


@pytest.mark.parametrize("method,kw,field", [
    ("compose", {"checkpoint": "x"}, "--checkpoint"),
    ("oracle", {"stage2_checkpoint": "x"}, "--stage2-checkpoint"),
    ("dispose-stage1", {"stage2_checkpoint": "x"}, "--stage2-checkpoint"),
    ("compose+stage2", {"checkpoint": "x", "stage2_checkpoint": "y"}, "--checkpoint"),
    ("nonsense", {}, "--method"),
])
def test_checkpoints_a_method_cannot_use_are_errors(method, kw, field):
    with pytest.raises(DisposeInputError) as e:
        make_method(method, **kw)
    assert e.value.field == field


def test_shipped_stage1_warns_outside_its_training_rigs():
    import warnings

    from dispose.pipeline.learned import SHIPPED_STAGE1_VIEWS
    m = make_learned_method("dispose-stage1")
    big = generate_frames(SceneConfig(num_people=(1, 1), num_views=SHIPPED_STAGE1_VIEWS[1] + 1, seed=0), 1)
    with pytest.warns(UserWarning, match="trained on 3-8 cameras"):
        m.predict_batch(big)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # once per camera count, and never inside the range
        m.predict_batch(big)
        m(generate_frames(SceneConfig(num_people=(1, 1), num_views=5, seed=0), 1)[0])


def test_bad_checkpoint_config_names_file_and_key(tmp_path):
    import shutil

    import yaml

    from dispose.pipeline.learned import DEFAULT_CHECKPOINT, load_stage1
    ckpt = tmp_path / "ckpt"
    shutil.copytree(DEFAULT_CHECKPOINT, ckpt)
    cfg = yaml.safe_load((ckpt / "model.yaml").read_text())
    cfg["denoiser"]["d_model"] = "wide"
    (ckpt / "model.yaml").write_text(yaml.safe_dump(cfg))
    with pytest.raises(DisposeInputError, match="expected an integer") as e:
        load_stage1(ckpt)
    assert e.value.field == "denoiser.d_model" and e.value.file.endswith("model.yaml")


def test_shipped_stage1_finds_everyone_on_a_12_camera_rig():
    """People seen by 12 cameras: the dominant sub-edges (max_exact_clique), not 4000+ exact ones per person.
    Frame 4 of this scene decoded nobody with every sub-edge (docs/results.md, "Rigs with more cameras")."""
    import warnings

    from dispose.assignment.inputs import prepare_frames
    frame = generate_frames(SceneConfig(num_people=(1, 4), num_views=12, seed=0), 6)[4]
    m = make_learned_method("dispose-stage1")
    graph = prepare_frames([frame], m.model.cfg)[0].hypergraph
    assert graph.dominant and not graph.truncated and graph.num_edges < 1000
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the out-of-range rig warning
        pred = m(frame)
    d = np.linalg.norm(pred.poses[:, None, 2] - frame.gt.poses[None, :, 2], axis=-1)  # (P, G) root mm
    assert pred.poses.shape[0] == frame.gt.num_people == 3 and (d.min(0) < 100).all()


def test_stage1_runs_with_the_pipelines_torch_threads(monkeypatch):
    """PipelineConfig.torch_threads holds for Stage I too (per frame and batched), and the caller's count is restored."""
    import torch
    from dispose.pipeline.methods import PipelineConfig
    frames = generate_frames(SceneConfig(num_people=(1, 1), num_views=3, seed=5), 2)
    seen = []
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        m = make_learned_method("dispose-stage1", PipelineConfig(torch_threads=1))
        associate = m.model.associate
        monkeypatch.setattr(m.model, "associate", lambda fr: seen.append(torch.get_num_threads()) or associate(fr))
        m(frames[0])
        m.predict_batch(frames)
        assert seen == [1, 1] and torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
