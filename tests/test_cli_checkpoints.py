"""Checkpoint flags (`--checkpoint`, `--stage2-checkpoint`, `train --init`, `--pseudo-labels`): a missing
path, a damaged weights file and the other stage's checkpoint are refused up front, each by its own
message and naming the flag (a fresh-user audit)."""
from __future__ import annotations

import shutil
from pathlib import Path

import pytest

import dispose
from dispose.cli.main import main
from dispose.errors import DisposeInputError

SHIPPED = Path(dispose.__file__).resolve().parent / "checkpoints"


@pytest.fixture
def runs(tmp_path):
    """A Stage I and a Stage II run folder (as `dispose train stage1|stage2` export them, here the shipped
    weights) and a Stage I weights file cut short, with its YAML beside it and without."""
    run1, run2 = tmp_path / "run1", tmp_path / "run2"
    run1.mkdir()
    run2.mkdir()
    shutil.copy(SHIPPED / "stage1" / "model.safetensors", run1 / "stage1.safetensors")
    shutil.copy(SHIPPED / "stage1" / "model.yaml", run1 / "stage1.yaml")
    shutil.copy(SHIPPED / "stage2" / "stage2.safetensors", run2 / "model.safetensors")
    shutil.copy(SHIPPED / "stage2" / "stage2.yaml", run2 / "model.yaml")
    whole = (run1 / "stage1.safetensors").read_bytes()
    (tmp_path / "cut.safetensors").write_bytes(whole[: len(whole) // 2])  # no YAML beside it
    (tmp_path / "cut_with_yaml.safetensors").write_bytes(whole[: len(whole) // 2])
    shutil.copy(run1 / "stage1.yaml", tmp_path / "cut_with_yaml.yaml")
    return tmp_path


def test_either_stage_flag_refuses_the_other_stage_and_damaged_files_before_reading_data(runs, capsys):
    base = ["predict", "--calibration", str(runs / "run1" / "stage1.yaml"), "--detections", str(runs / "none"),
            "--out", str(runs / "p.json")]  # the detections do not exist: the checkpoint errors come first
    cases = [
        (["--checkpoint", runs / "run2"], "field '--checkpoint': this is a Stage II checkpoint"),
        (["--checkpoint", runs / "run2" / "model.safetensors"], "field '--checkpoint': this is a Stage II checkpoint"),
        (["--stage2-checkpoint", runs / "run1"], "field '--stage2-checkpoint': this is a Stage I run folder"),
        (["--stage2-checkpoint", runs / "run1" / "stage1.safetensors"],
         "field '--stage2-checkpoint': this is a Stage I checkpoint"),
        (["--method", "mvpose+stage2", "--checkpoint", runs / "run1"], "--method <solver>+stage2 has no Stage I"),
        (["--checkpoint", runs / "cut.safetensors"], "field '--checkpoint': cannot read weights: the file is damaged"),
        (["--checkpoint", runs / "cut_with_yaml.safetensors"], "field '--checkpoint': cannot read weights: the file"),
        (["--stage2-checkpoint", runs / "cut.safetensors"], "field '--stage2-checkpoint': cannot read weights: the"),
        (["--checkpoint", runs / "nothere.safetensors"], "field '--checkpoint': no such file or folder"),
        (["--stage2-checkpoint", runs / "nothere"], "field '--stage2-checkpoint': no such file or folder"),
    ]
    for extra, message in cases:
        assert main(base + [str(x) for x in extra]) == 2
        assert message in capsys.readouterr().err, extra


def test_the_up_front_check_accepts_each_stage_on_its_own_flag(runs):
    from dispose.pipeline.parallel import MethodSpec
    MethodSpec("dispose", checkpoint=str(runs / "run1"), stage2_checkpoint=str(runs / "run2")).check()
    MethodSpec("mvpose+stage2", checkpoint=str(runs / "run2" / "model.safetensors")).check()
    with pytest.raises(DisposeInputError, match="Stage II checkpoint") as e:
        MethodSpec("dispose-stage1", checkpoint=str(runs / "run2")).check()
    assert e.value.field == "--checkpoint"


@pytest.mark.parametrize("stage, init, message", [
    ("stage1", "cut.safetensors", "cannot read weights: the file is damaged"),  # not "no config YAML beside"
    ("stage2", "cut.safetensors", "cannot read weights: the file is damaged"),
    ("stage1", "nonexist.safetensors", "no such file or folder"),
    ("stage2", "nonexist.safetensors", "no such file or folder"),  # not "no Stage II weights found"
])
def test_train_init_names_a_damaged_or_missing_file_as_such(runs, capsys, stage, init, message):
    assert main(["train", stage, "--init", str(runs / init), "--out", str(runs / "out"), "--steps", "1"]) == 2
    err = capsys.readouterr().err
    assert f"field '--init': {message}" in err
    assert not (runs / "out").exists()


def test_a_missing_pseudo_label_folder_is_named_missing(tmp_path):
    from dispose.training.recorded_labels import labels_folder
    with pytest.raises(DisposeInputError, match="no such folder") as e:  # not "not a pseudo-label folder"
        labels_folder(tmp_path / "nothere")
    assert e.value.field == "--pseudo-labels"
    (tmp_path / "empty").mkdir()
    with pytest.raises(DisposeInputError, match="not a pseudo-label folder"):
        labels_folder(tmp_path / "empty")


def test_check_safetensors_reads_only_the_header(runs):
    from dispose.weights import check_safetensors
    assert check_safetensors(runs / "run1" / "stage1.safetensors") == runs / "run1" / "stage1.safetensors"
    with pytest.raises(DisposeInputError, match="damaged") as e:
        check_safetensors(runs / "cut.safetensors", field="--init")
    assert e.value.field == "--init" and "copy or export the weights again" in e.value.fix
    (runs / "text.safetensors").write_text("not weights")
    with pytest.raises(DisposeInputError, match="damaged or not a .safetensors file"):
        check_safetensors(runs / "text.safetensors")
