"""CMU Panoptic sequences: calibration, ``body3DScene`` ground truth and HD image paths.

A sequence directory ``<seq>/`` holds ``calibration_<seq>.json``,
``hdPose3d_stage1_coco19/body3DScene_<frame:08d>.json`` and optionally
``hdImgs/00_XX/00_XX_<frame:08d>.jpg``. Coordinates are converted at load time
from cm, y down to the project's mm, z up with the release's remap
``(x, y, z) -> (x, z, -y)`` (the same as :func:`read_panoptic_calibration`). The
views of the returned frames have no detections; detections are simulated or
read elsewhere.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from dispose.data.calibration import CM_TO_MM, PANOPTIC_TO_ZUP, read_panoptic_calibration
from dispose.data.frames import Frame, GroundTruth, ViewDetections
from dispose.data.skeletons import PANOPTIC15
from dispose.errors import DisposeInputError
from dispose.fileio import read_json
from dispose.geometry import Cameras

GT_DIR = "hdPose3d_stage1_coco19"
GT_PATTERN = re.compile(r"body3DScene_(\d+)\.json$")
NUM_COCO19 = 19
# release: panoptic_dataset.py, a joint with confidence <= 0.1 is invisible
VISIBILITY_THRESHOLD = 0.1
# The test split of VoxelPose, Faster-VoxelPose, SelfPose3d, MVGFormer, MvP and DisPOSE (evaluation_and_peers.md
# §1a): these four sequences, every 12th ground-truth file (sorted) of each
TEST_SEQUENCES = ("160906_pizza1", "160422_haggling1", "160906_ian5", "160906_band4")
TEST_STRIDE = 12


def read_body3d_scene(path: str | Path, z_up: bool = True) -> GroundTruth:
    """Read one ``body3DScene_<frame>.json``.

    Returns:
        GroundTruth with poses (P, 15, 3) in mm (Panoptic-15 = the first 15 of joints19),
        visible (P, 15) = confidence > 0.1, ids = Panoptic body ids. People whose root
        (mid-hip, Panoptic-15 index 2) is invisible are dropped.
    """
    path = Path(path)
    if not path.is_file():
        raise DisposeInputError("ground-truth file not found", file=path, fix="check the sequence directory")
    doc = read_json(path, fix="re-download the file")
    bodies = doc.get("bodies") if isinstance(doc, dict) else None
    if not isinstance(bodies, list):
        raise DisposeInputError("missing body list", file=path, field="bodies", fix="use a Panoptic body3DScene file")
    M = PANOPTIC_TO_ZUP if z_up else np.eye(3)
    J = PANOPTIC15.num_joints
    poses, vis, ids = [], [], []
    seen_ids: set[int] = set()
    for n, body in enumerate(bodies):
        if not isinstance(body, dict) or "joints19" not in body or "id" not in body:
            raise DisposeInputError("body without 'id' or 'joints19'", file=path, field=f"bodies[{n}]",
                                    fix="use a Panoptic body3DScene file")
        try:
            joints = np.asarray(body["joints19"], dtype=np.float64)
        except (TypeError, ValueError):
            joints = None  # text among the numbers, or nested lists of other lengths
        if joints is None or joints.size != NUM_COCO19 * 4 or not np.isfinite(joints).all():
            got = ("NaN, inf or text among them" if joints is None or joints.size == NUM_COCO19 * 4
                   else f"{joints.size} numbers")
            raise DisposeInputError(f"expected 76 finite numbers, got {got}", file=path,
                                    field=f"bodies[{n}].joints19", fix="store 19 x (x, y, z, confidence)")
        body_id = body["id"]
        if isinstance(body_id, bool) or not isinstance(body_id, int) or body_id < 0:
            raise DisposeInputError(f"id {body_id!r} is not an integer >= 0", file=path, field=f"bodies[{n}].id",
                                    fix="give every body an integer id")
        if body_id in seen_ids:
            raise DisposeInputError(f"id {body_id} is given to two bodies (identities would be mixed)", file=path,
                                    field=f"bodies[{n}].id", fix="give every body of a frame its own id")
        seen_ids.add(body_id)
        joints = joints.reshape(NUM_COCO19, 4)[:J]
        visible = joints[:, 3] > VISIBILITY_THRESHOLD
        if not visible[PANOPTIC15.root]:
            continue
        poses.append(joints[:, :3] @ M.T * CM_TO_MM)
        vis.append(visible)
        ids.append(body_id)
    P = len(poses)
    return GroundTruth(poses=np.stack(poses) if P else np.zeros((0, J, 3)),
                       visible=np.stack(vis) if P else np.zeros((0, J), dtype=bool),
                       ids=np.asarray(ids, dtype=np.int64), joint_set=PANOPTIC15.name)


def _find_calibration(seq_dir: Path) -> Path:
    named = seq_dir / f"calibration_{seq_dir.name}.json"
    if named.is_file():
        return named
    found = sorted(seq_dir.glob("calibration_*.json"))
    if not found:
        raise DisposeInputError("no calibration_<seq>.json", file=seq_dir, field="calibration",
                                fix="put the sequence's Panoptic calibration file in its directory")
    return found[0]


@dataclass(frozen=True)
class PanopticSequence:
    """A Panoptic sequence on disk; frames are read lazily with :meth:`frame`.

    Attributes:
        seq_dir: the sequence directory.
        cameras: the selected HD cameras (mm, z up).
        frame_indices: sorted frame numbers that have a ground-truth file.
    """

    seq_dir: Path
    cameras: Cameras
    frame_indices: tuple[int, ...]

    @staticmethod
    def open(seq_dir: str | Path, setup: str | None = "CMU0", cameras: Sequence[str] | None = None
             ) -> "PanopticSequence":
        """Open ``seq_dir`` with a camera ``setup`` (see PANOPTIC_SETUPS) or explicit ``cameras``."""
        seq_dir = Path(seq_dir)
        if not seq_dir.is_dir():
            raise DisposeInputError("sequence directory not found", file=seq_dir, fix="check the path")
        cams = read_panoptic_calibration(_find_calibration(seq_dir), cameras=cameras,
                                         setup=None if cameras is not None else setup)
        gt_dir = seq_dir / GT_DIR
        indices = sorted(int(m.group(1)) for p in gt_dir.glob("body3DScene_*.json")
                         if (m := GT_PATTERN.search(p.name)))
        return PanopticSequence(seq_dir=seq_dir, cameras=cams, frame_indices=tuple(indices))

    @property
    def name(self) -> str:
        return self.seq_dir.name

    def __len__(self) -> int:
        return len(self.frame_indices)

    def gt_path(self, index: int) -> Path:
        return self.seq_dir / GT_DIR / f"body3DScene_{index:08d}.json"

    def image_path(self, camera: str, index: int) -> Path:
        return self.seq_dir / "hdImgs" / camera / f"{camera}_{index:08d}.jpg"

    def frame(self, index: int) -> Frame:
        """The frame ``index`` (a Panoptic frame number) with GT, cameras and image paths."""
        if index not in self.frame_indices:
            span = f"{self.frame_indices[0]}..{self.frame_indices[-1]}" if self.frame_indices else "none"
            raise DisposeInputError(f"frame {index} has no ground truth (available: {len(self)} frames, {span})",
                                    file=self.seq_dir / GT_DIR, field="frames",
                                    fix="ask for a frame that has a body3DScene file")
        paths = tuple(self.image_path(c, index) for c in self.cameras.names)
        return Frame(index=index, cameras=self.cameras,
                     views=tuple(ViewDetections.empty() for _ in self.cameras.names),
                     gt=read_body3d_scene(self.gt_path(index)),
                     image_paths=tuple(p if p.is_file() else None for p in paths),
                     meta={"dataset": "panoptic", "sequence": self.name})


def load_panoptic(seq_dir: str | Path, setup: str | None = "CMU0", cameras: Sequence[str] | None = None,
                  frames: Iterable[int] | None = None, stride: int = 1) -> list[Frame]:
    """Load Panoptic frames with ``setup`` or explicit ``cameras``: ``frames``, else every ``stride``-th frame
    with ground truth (the sorted ground-truth files sliced ``[::stride]``; :data:`TEST_STRIDE` for the test
    protocol)."""
    seq = PanopticSequence.open(seq_dir, setup=setup, cameras=cameras)
    wanted = seq.frame_indices[::stride] if frames is None else tuple(int(f) for f in frames)
    return [seq.frame(f) for f in wanted]
