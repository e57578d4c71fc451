"""BODY25 text reader: the real Shelf files, a hand-written file, round trip and malformed input."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from dispose.data.body25 import Body25Frame, read_body25, write_body25
from dispose.data.calibration import read_voxelpose_calibration
from dispose.data.shelf import read_actors_gt
from dispose.data.skeletons import BODY25
from dispose.errors import DisposeInputError

SHELF_SIZE = (1032, 776)
# BODY25 joint -> SHELF14 joint with the same anatomical meaning
BODY25_TO_SHELF14 = {11: 0, 10: 1, 9: 2, 12: 3, 13: 4, 14: 5, 4: 6, 3: 7, 2: 8, 5: 9, 6: 10, 7: 11}


@pytest.fixture(scope="module")
def shelf_seqs(data_root):
    return [read_body25(data_root / "shelf" / "openpose_body25" / f"{v}.txt", SHELF_SIZE, first_frame=300)
            for v in range(5)]


def test_real_shelf_files(shelf_seqs):
    for seq in shelf_seqs:
        assert len(seq) == 301 and seq.frame_indices == range(300, 601)
        for f in (300, 450, 600):
            fr = seq.frame(f)
            assert len(fr.candidates) == 25 and len(fr.pafs) == 26
            for k, (a, b) in enumerate(BODY25.limbs):
                assert fr.pafs[k].shape == (len(fr.candidates[a]), len(fr.candidates[b]))
            c = np.concatenate(fr.candidates)
            assert (c[:, 0] >= 0).all() and (c[:, 0] <= SHELF_SIZE[0] - 1).all()
            assert (c[:, 1] >= 0).all() and (c[:, 1] <= SHELF_SIZE[1] - 1).all()
            assert (c[:, 2] >= 0).all() and (c[:, 2] <= 1.01).all()
    with pytest.raises(DisposeInputError, match="frame 299.*300..600"):
        shelf_seqs[0].frame(299)
    with pytest.raises(DisposeInputError, match="frame 601"):
        shelf_seqs[0].frame(601)


def test_candidates_are_in_pixels_near_projected_gt(shelf_seqs, data_root):
    """Pixel scaling check: nearest candidates lie a median < 30 px from projected GT (README: 11-22 px)."""
    cams = read_voxelpose_calibration(data_root / "shelf" / "calibration_shelf.json", image_size=SHELF_SIZE)
    gts = read_actors_gt(data_root / "shelf" / "actorsGT.mat")
    dists = [[] for _ in range(5)]
    for f in range(300, 601, 10):
        gt = gts[f]
        if gt.num_people == 0:
            continue
        uv, depth = cams.project(torch.as_tensor(gt.poses))  # (V, P, 14, 2)
        seen = cams.inside_image(uv) & (depth > 0)
        for v, seq in enumerate(shelf_seqs):
            fr = seq.frame(f)
            for b25, s14 in BODY25_TO_SHELF14.items():
                cand = fr.candidates[b25]
                for p in range(gt.num_people):
                    if len(cand) and seen[v, p, s14]:
                        dists[v].append(np.linalg.norm(cand[:, :2] - uv[v, p, s14].numpy(), axis=1).min())
    medians = [float(np.median(d)) for d in dists]
    assert all(m < 30 for m in medians), medians


TINY = """4 2
1 0.5 0.25 0.9
2 0.1 0.2 0.3 0.4 0.8 0.7
""" + "0\n" * 23 + """0.6 0.2
""" + "\n" * 25 + """
3 0.0 0.5 1.0 0.0 0.5 1.0 0.5 0.5 0.5
""" + "0\n" * 24 + "\n" * 26


def test_tiny_hand_written_file(tmp_path):
    path = tmp_path / "tiny.txt"
    path.write_text(TINY)
    seq = read_body25(path, image_size=(101, 51), first_frame=10)
    assert len(seq) == 2 and seq.frame_indices == range(10, 12)
    f0, f1 = seq.frame(10), seq.frame(11)
    np.testing.assert_allclose(f0.candidates[0], [[50.0, 12.5, 0.9]])
    np.testing.assert_allclose(f0.candidates[1], [[10.0, 15.0, 0.8], [20.0, 20.0, 0.7]])
    # limb 15 is neck(1)->nose(0): shape (2, 1); limb 0 neck(1)->mid-hip(8): (2, 0)
    assert f0.pafs[0].shape == (2, 0)
    limb = BODY25.limbs.index((1, 0))
    np.testing.assert_allclose(f0.pafs[limb], [[0.6], [0.2]])
    np.testing.assert_allclose(f1.candidates[0], [[0.0, 0.0, 0.5], [50.0, 25.0, 0.5], [100.0, 50.0, 0.5]])
    assert all(len(c) == 0 for c in f1.candidates[1:])


def test_write_read_round_trip(tmp_path, rng):
    cands = tuple(np.column_stack([rng.uniform(0, 639, n), rng.uniform(0, 479, n), rng.uniform(0, 1, n)])
                  for n in rng.integers(0, 4, size=25))
    pafs = tuple(rng.uniform(0, 1, (len(cands[a]), len(cands[b]))) for a, b in BODY25.limbs)
    path = tmp_path / "rt.txt"
    write_body25(path, [Body25Frame(cands, pafs)] * 3, (640, 480))
    back = read_body25(path, (640, 480))
    assert len(back) == 3
    for c, d in zip(cands, back.frame(2).candidates):
        np.testing.assert_allclose(c, d, rtol=1e-7, atol=1e-6)
    for p, q in zip(pafs, back.frame(2).pafs):
        np.testing.assert_allclose(p, q, rtol=1e-7)


@pytest.mark.parametrize("text, match", [
    ("", "empty"),
    ("3 1\n" + "0\n" * 25, "skeleton type"),
    ("4 2\n" + "0\n" * 25, "ends early in frame 1"),
    ("4 1\n1 0.5 0.5\n", "ends early in frame 0"),
    ("4 1\n1.5\n", "frame 0.*non-negative integer"),
    ("4 1\n-1\n", "joint 0 count"),
    ("4 1\n" + "0\n" * 25 + "7\n", "left after"),
    ("4 1\nabc\n", "non-numeric"),
    ("4 1\n1 nan 0.5 0.5\n" + "0\n" * 24, "NaN"),
])
def test_malformed_files(tmp_path, text, match):
    path = tmp_path / "bad.txt"
    path.write_text(text)
    with pytest.raises(DisposeInputError, match=match) as info:
        read_body25(path, (100, 100))
    assert "bad.txt" in str(info.value)


def test_missing_file(tmp_path):
    with pytest.raises(DisposeInputError, match="not found"):
        read_body25(tmp_path / "none.txt", (100, 100))


def test_unreadable_inputs_are_clear_errors(tmp_path, data_root):
    """UTF-16 BODY25 text and a damaged actorsGT.mat ended in UnicodeDecodeError / MatReadError tracebacks."""
    text = (data_root / "shelf" / "openpose_body25" / "0.txt").read_text()
    (tmp_path / "0.txt").write_bytes(text[:2000].encode("utf-16"))
    with pytest.raises(DisposeInputError, match="not UTF-8") as e:
        read_body25(tmp_path / "0.txt", (1032, 776))
    assert "UTF-8" in e.value.fix
    for content in (b"", b"just some text, not MATLAB"):
        (tmp_path / "actorsGT.mat").write_bytes(content)
        with pytest.raises(DisposeInputError, match="not a readable MATLAB file"):
            read_actors_gt(tmp_path / "actorsGT.mat")


def test_body25_files_of_different_lengths_warn(tmp_path, data_root):
    from dispose.data.user_detections import load_user_frames
    shelf = data_root / "shelf"
    cams = read_voxelpose_calibration(shelf / "calibration_shelf.json", image_size=(1032, 776))
    for v in range(5):
        seq = read_body25(shelf / "openpose_body25" / f"{v}.txt", (1032, 776))
        write_body25(tmp_path / f"{v}.txt", list(seq.frames[: 3 if v == 2 else 6]), (1032, 776))
    with pytest.warns(UserWarning, match=r"different numbers of frames: 2.txt \(3\) against 6"):
        frames = load_user_frames(tmp_path, cams, "body25")
    assert len(frames) == 6
