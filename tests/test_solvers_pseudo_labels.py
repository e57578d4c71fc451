"""Tests of the pseudo-label format, writer/reader, curation and generator (dispose.solvers.pseudo_labels)."""
from __future__ import annotations

import json
from functools import partial

import numpy as np
import pytest
import torch

from dispose.data.frames import Frame
from dispose.errors import DisposeInputError
from dispose.geometry import Cameras
from dispose.solvers.mvpose import solve_mvpose
from dispose.solvers.pseudo_label_format import NOT_RECORDED, config_differences
from dispose.solvers.pseudo_labels import (FORMAT_VERSION, CurationConfig, PseudoLabelConfig, PseudoLabelFrame,
                                           PseudoLabelWriter, curate_pseudo_2d, generate_pseudo_labels,
                                           read_pseudo_labels)
from solvers_scene import make_views, random_people


def _frames(cams: Cameras, rng, n: int, people: int = 3) -> list[Frame]:
    out = []
    for i in range(n):
        gt = random_people(rng, people)
        out.append(Frame(index=10 * i, cameras=cams, views=make_views(cams, gt, rng, noise_px=1.5),
                         meta={"gt": gt}))
    return out


def _record(rng, index: int, V: int = 3) -> PseudoLabelFrame:
    counts = rng.integers(0, 4, size=V)
    P = int(rng.integers(0, 3))
    corr = np.stack([rng.integers(-1, max(c, 1), size=P) if c else np.full(P, -1) for c in counts], 1)
    return PseudoLabelFrame(index=index, poses2d=tuple(rng.normal(size=(c, 15, 3)) for c in counts),
                            correspondences=corr.reshape(P, V), poses3d=rng.normal(size=(P, 15, 3)) * 1000,
                            joint_conf=rng.uniform(size=(P, 15)), person_valid=rng.uniform(size=P) > 0.5,
                            person_score=rng.uniform(size=P))


def _assert_same(a: PseudoLabelFrame, b: PseudoLabelFrame) -> None:
    assert a.index == b.index and len(a.poses2d) == len(b.poses2d)
    for x, y in zip(a.poses2d, b.poses2d):
        np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-3)
    np.testing.assert_array_equal(a.correspondences, b.correspondences)
    np.testing.assert_allclose(a.poses3d, b.poses3d, rtol=1e-6, atol=1e-3)
    np.testing.assert_allclose(a.joint_conf, b.joint_conf, rtol=1e-6)
    np.testing.assert_array_equal(a.person_valid, b.person_valid)
    np.testing.assert_allclose(a.person_score, b.person_score, rtol=1e-6)


# --------------------------------------------------------------------------- format
def test_round_trip(tmp_path, rng):
    records = [_record(rng, i) for i in range(7)]
    with PseudoLabelWriter(tmp_path / "pl", 3, ("a", "b", "c"), {"note": 1}, chunk_size=3) as w:
        for r in records:
            w.add(r)
    labels = read_pseudo_labels(tmp_path / "pl")
    assert len(labels) == 7 and labels.camera_names == ("a", "b", "c") and labels.config == {"note": 1}
    for r in records:
        _assert_same(labels.frame(labels.position(r.index)), r)
    index = json.loads((tmp_path / "pl" / "index.json").read_text())
    assert index["version"] == FORMAT_VERSION and [c["num_frames"] for c in index["chunks"]] == [3, 3, 1]
    assert not list((tmp_path / "pl").glob("*.tmp"))
    with np.load(tmp_path / "pl" / index["chunks"][0]["file"], allow_pickle=False) as z:
        assert z["det_poses"].dtype == np.float32


def test_empty_directory_reads_as_no_frames(tmp_path):
    PseudoLabelWriter(tmp_path / "pl", 4).close()
    labels = read_pseudo_labels(tmp_path / "pl")
    assert len(labels) == 0 and labels.correspondences.shape == (0, 4)


def test_version_and_format_mismatch(tmp_path, rng):
    with PseudoLabelWriter(tmp_path, 3) as w:
        w.add(_record(rng, 0))
    index_file = tmp_path / "index.json"
    index = json.loads(index_file.read_text())
    index_file.write_text(json.dumps({**index, "version": FORMAT_VERSION + 1}))
    with pytest.raises(DisposeInputError, match="version"):
        read_pseudo_labels(tmp_path)
    with pytest.raises(DisposeInputError, match="version"):
        PseudoLabelWriter(tmp_path, 3)
    index_file.write_text(json.dumps({**index, "format": "other"}))
    with pytest.raises(DisposeInputError, match="format"):
        read_pseudo_labels(tmp_path)
    with pytest.raises(DisposeInputError, match="index"):
        read_pseudo_labels(tmp_path / "nowhere")


def test_config_differences_lists_dotted_keys():
    old = {"a": 1, "b": {"c": [1, 2], "d": "x"}}
    assert config_differences(old, old) == []
    assert config_differences(old, {"a": 1, "b": {"c": [1, 3]}, "e": 0}) == [
        ("config.b.c", [1, 2], [1, 3]), ("config.b.d", "x", NOT_RECORDED), ("config.e", NOT_RECORDED, 0)]


def test_writer_refuses_a_file_as_directory(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(DisposeInputError, match="not a directory"):
        PseudoLabelWriter(tmp_path / "f", 3)


def test_corrupted_chunk_is_reported(tmp_path, rng):
    with PseudoLabelWriter(tmp_path, 3) as w:
        w.add(_record(rng, 0))
        w.add(_record(rng, 1))
    file = tmp_path / json.loads((tmp_path / "index.json").read_text())["chunks"][0]["file"]
    with np.load(file) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["joint_conf"] = arrays["joint_conf"][:, :14]
    np.savez(file, **arrays)
    with pytest.raises(DisposeInputError, match="joint_conf"):
        read_pseudo_labels(tmp_path)
    file.unlink()
    with pytest.raises(DisposeInputError, match="missing"):
        read_pseudo_labels(tmp_path)


def test_writer_rejects_bad_frames(tmp_path, rng):
    w = PseudoLabelWriter(tmp_path, 3)
    rec = _record(rng, 5)
    w.add(rec)
    with pytest.raises(DisposeInputError, match="already"):
        w.add(rec)
    bad = PseudoLabelFrame(6, rec.poses2d, np.zeros((1, 2), np.int64), np.zeros((1, 15, 3)), np.zeros((1, 15)),
                           np.ones(1, bool), np.ones(1))
    with pytest.raises(DisposeInputError, match="shapes"):
        w.add(bad)
    w.close()
    with pytest.raises(DisposeInputError, match="num_views"):
        PseudoLabelWriter(tmp_path, 4)


# --------------------------------------------------------------------------- curation
def test_curation_keeps_replaces_and_drops(ring_cameras):
    cams = ring_cameras.subset([0])
    X = torch.tensor([[[0.0, 0.0, 1000.0]] * 15], dtype=torch.float64)  # (1, 15, 3) at the image centre
    uv = cams.project(X)[0][0, 0].numpy()  # (15, 2)
    det = np.concatenate([uv + 5.0, np.full((15, 1), 0.9)], -1)[None]  # agrees within 16 px
    det[0, 1, :2] += 40.0  # disagrees -> replaced by the reprojection
    det[0, 2, 2] = 0.1  # 2D unconfident -> replaced
    conf3d = np.full((1, 15), 0.7)
    conf3d[0, 3] = 0.1  # 3D unconfident -> 2D kept as it is
    det[0, 3, :2] += 100.0
    poses3d = X.numpy().copy()
    poses3d[0, 5] = (5000.0, 0.0, 1000.0)  # reprojects outside the image, disagrees -> dropped
    poses3d[0, 6] = (5000.0, 0.0, 1000.0)
    det[0, 6, 2] = 0.1  # ... but an unconfident 2D joint is left alone
    out = curate_pseudo_2d(cams, (det[0:1].copy(),), np.array([[0]]), poses3d, conf3d, CurationConfig())[0][0]
    np.testing.assert_allclose(out[0], det[0, 0])
    np.testing.assert_allclose(out[1], np.append(uv[1], 0.7))
    np.testing.assert_allclose(out[2], np.append(uv[2], 0.7))
    np.testing.assert_allclose(out[3], det[0, 3])
    np.testing.assert_allclose(out[5], 0.0)
    np.testing.assert_allclose(out[6], det[0, 6])


# --------------------------------------------------------------------------- generation
def test_generate_on_synthetic_frames(tmp_path, ring_cameras, rng):
    frames = _frames(ring_cameras, rng, 3)
    summary = generate_pseudo_labels(frames, solve_mvpose, tmp_path / "pl", progress=False)
    assert summary.num_frames == 3 and summary.num_skipped == 0 and summary.rejected_skeletons == 0
    assert summary.people_per_frame == {3: 3} and summary.views_per_person == {5: 9} and summary.num_people == 9
    labels = read_pseudo_labels(tmp_path / "pl")
    for k, frame in enumerate(frames):
        rec = labels.frame(k)
        assert rec.index == frame.index and rec.person_valid.all()
        gt = frame.meta["gt"]
        err = np.linalg.norm(rec.poses3d[:, None] - gt[None], axis=-1).mean(-1)  # (P, P_gt) mm
        assert err.min(1).max() < 20.0 and len(set(err.argmin(1))) == 3
        for v in range(5):
            assert rec.poses2d[v].shape == frame.views[v].poses.shape
            assert np.abs(rec.poses2d[v][..., :2] - frame.views[v].poses[..., :2]).max() < 16.0 + 1e-3
    assert labels.config["pseudo_labels"]["triangulation"]["dropout_threshold_px"] == 16.0


class _Interrupt(Exception):
    pass


def test_resume_after_interruption(tmp_path, ring_cameras, rng):
    frames = _frames(ring_cameras, rng, 6, people=2)
    cfg = PseudoLabelConfig(chunk_size=2)
    calls = []

    def flaky(cams, views):
        calls.append(1)
        if len(calls) == 4:
            raise _Interrupt
        return solve_mvpose(cams, views)

    with pytest.raises(_Interrupt):
        generate_pseudo_labels(frames, flaky, tmp_path / "pl", cfg, progress=False)
    partial_labels = read_pseudo_labels(tmp_path / "pl")
    assert partial_labels.frame_index.tolist() == [0, 10, 20]
    summary = generate_pseudo_labels(frames, solve_mvpose, tmp_path / "pl", cfg, progress=False)
    assert summary.num_skipped == 3 and summary.num_frames == 3
    resumed = read_pseudo_labels(tmp_path / "pl")
    generate_pseudo_labels(frames, partial(solve_mvpose), tmp_path / "fresh", cfg, progress=False)
    fresh = read_pseudo_labels(tmp_path / "fresh")
    assert sorted(resumed.frame_index.tolist()) == [f.index for f in frames]
    for idx in fresh.frame_index:
        _assert_same(resumed.frame(resumed.position(int(idx))), fresh.frame(fresh.position(int(idx))))
    with pytest.raises(DisposeInputError, match="settings"):
        generate_pseudo_labels(frames, solve_mvpose, tmp_path / "pl", PseudoLabelConfig(curate_2d=False),
                               progress=False)
    again = generate_pseudo_labels(frames, solve_mvpose, tmp_path / "pl", cfg, resume=False, progress=False)
    assert again.num_skipped == 0 and len(read_pseudo_labels(tmp_path / "pl")) == 6


def test_resume_with_other_run_settings_is_refused(tmp_path, ring_cameras, rng):
    frames = _frames(ring_cameras, rng, 2, people=1)
    generate_pseudo_labels(frames[:1], solve_mvpose, tmp_path / "pl", progress=False, run={"solver": "mvpose"})
    with pytest.raises(DisposeInputError, match="config.run.solver was 'mvpose', now 'compose'") as e:
        generate_pseudo_labels(frames, solve_mvpose, tmp_path / "pl", progress=False, run={"solver": "compose"})
    assert e.value.field == "config.run.solver"
    with pytest.raises(DisposeInputError, match="config.run was"):  # labelled with a run, resumed without
        generate_pseudo_labels(frames, solve_mvpose, tmp_path / "pl", progress=False)
    summary = generate_pseudo_labels(frames, solve_mvpose, tmp_path / "pl", progress=False, run={"solver": "mvpose"})
    assert summary.num_skipped == 1 and read_pseudo_labels(tmp_path / "pl").config["run"] == {"solver": "mvpose"}


def test_generate_input_errors(tmp_path, ring_cameras, rng):
    with pytest.raises(DisposeInputError, match="frames"):
        generate_pseudo_labels([], solve_mvpose, tmp_path, progress=False)
    frames = _frames(ring_cameras, rng, 1)
    small = ring_cameras.subset([0, 1])
    frames.append(Frame(index=99, cameras=small, views=make_views(small, random_people(rng, 1), rng)))
    with pytest.raises(DisposeInputError, match="views"):
        generate_pseudo_labels(frames, solve_mvpose, tmp_path / "x", progress=False)


def test_one_writer_at_a_time_and_a_killed_writers_temporaries_go(tmp_path, rng):
    """Two runs on one folder overwrote each other's chunks; a run killed mid-write left its temporary files."""
    (tmp_path / ".chunk_000000.npz.k3j2ab7q.tmp").write_bytes(b"half")
    (tmp_path / ".index.json.x9rt_1bz.tmp").write_text("{")
    (tmp_path / "notes.txt").write_text("mine")
    (tmp_path / ".draft.tmp").write_text("mine too")  # a user's: not of this writer's names
    (tmp_path / ".tmp-mine").mkdir()
    with PseudoLabelWriter(tmp_path, 3) as w:
        assert sorted(p.name for p in tmp_path.iterdir()) == [".draft.tmp", ".tmp-mine", "index.json", "lock",
                                                              "notes.txt"]
        with pytest.raises(DisposeInputError, match="another dispose pseudo-label run") as e:
            PseudoLabelWriter(tmp_path, 3)
        assert e.value.field == "--out"
        w.add(_record(rng, 0))
    with PseudoLabelWriter(tmp_path, 3) as again:  # released when the first one closed
        assert 0 in again
    assert len(read_pseudo_labels(tmp_path)) == 1
