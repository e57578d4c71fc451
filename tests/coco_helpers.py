"""Test helper: write synthetic Panoptic-15 detections as a COCO-17 keypoint-results folder."""
from __future__ import annotations

import numpy as np

# Panoptic-15 index of each COCO-17 joint (None: not in Panoptic-15 -> written with score 0).
P15_OF_COCO = (1, None, None, None, None, 3, 9, 4, 10, 5, 11, 6, 12, 7, 13, 8, 14)


def p15_to_coco(p15: np.ndarray) -> np.ndarray:
    """(*, 15, 3) Panoptic-15 -> (*, 17, 3) COCO-17 with the face joints missing."""
    out = np.zeros(p15.shape[:-2] + (17, 3))
    for c, p in enumerate(P15_OF_COCO):
        if p is not None:
            out[..., c, :] = p15[..., p, :]
    return out


def write_coco_folder(tmp_path, frames) -> None:
    """Write ``frames``' calibration and detections as a user would: ``tmp_path/calib.json`` (native
    format) and ``tmp_path/dets/<camera>.json`` (COCO results)."""
    from dispose.data.calibration import write_native_calibration
    from dispose.data.coco import write_coco_detections
    cams = frames[0].cameras
    write_native_calibration(cams, tmp_path / "calib.json")
    write_coco_detections(tmp_path / "dets", cams.names,
                          {f.index: [p15_to_coco(v.poses) for v in f.views] for f in frames})


def predict_on_coco_folder(tmp_path, method: str, extra: tuple[str, ...] = ()) -> int:
    """``dispose predict`` on the files of :func:`write_coco_folder`, output ``tmp_path/poses.json``; the exit code."""
    from dispose.cli.main import main
    return main(["predict", "--calibration", str(tmp_path / "calib.json"), "--detections", str(tmp_path / "dets"),
                 "--out", str(tmp_path / "poses.json"), "--method", method, *extra])


def predict_from_coco_folder(tmp_path, frames, method: str, extra: tuple[str, ...] = ()) -> int:
    """:func:`write_coco_folder`, then :func:`predict_on_coco_folder`; the exit code."""
    write_coco_folder(tmp_path, frames)
    return predict_on_coco_folder(tmp_path, method, extra)


def run_spec_interrupted_after(run_spec, frames: int):
    """A stand-in for ``dispose.cli.predict.run_spec`` that hands every finished chunk on as ``run_spec`` would,
    then raises KeyboardInterrupt (as Ctrl-C) once ``frames`` frames are done."""
    def interrupted(*args, on_chunk, **kw):
        seen = []

        def chunk(preds):
            on_chunk(preds)
            seen.extend(preds)
            if len(seen) >= frames:
                raise KeyboardInterrupt
        return run_spec(*args, on_chunk=chunk, **kw)
    return interrupted
