"""A bank of real 3D poses to draw synthetic people from.

:class:`PoseBank` keeps M complete Panoptic-15 poses (world mm, z up). Sampling
recentres each drawn pose horizontally on its root, turns it by a random yaw and
moves it to a random floor position; heights above the floor are kept as
recorded (Panoptic's floor is ``z = 0`` after the axis change below).

Panoptic ground truth (``hdPose3d_stage1_coco19/body3DScene_*.json``) is read with
:func:`dispose.data.panoptic.read_body3d_scene` (cm, y down -> mm, z up via
``(x, y, z) -> (x, z, -y)``; a joint is visible when its confidence exceeds 0.1);
the bank keeps the people whose 15 joints are all visible.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from dispose.data.panoptic import read_body3d_scene
from dispose.data.synthetic.placement import ROOT, place_people, recentre
from dispose.errors import DisposeInputError

NUM_JOINTS = 15
PANOPTIC_GT_GLOB = "*/hdPose3d_stage1_coco19/*.json"


@dataclass(frozen=True)
class PanopticBankConfig:
    """Which Panoptic ground-truth files feed a bank.

    Attributes:
        max_files: read at most this many scene files (sorted by path); 0 = all.
    """

    max_files: int = 0


def _complete_people(path: Path) -> np.ndarray:
    """(P, 15, 3) mm poses of the people of one scene file whose 15 joints are all visible."""
    gt = read_body3d_scene(path)
    return np.asarray(gt.poses, dtype=np.float64)[np.asarray(gt.visible, dtype=bool).all(axis=1)]


class PoseBank:
    """M complete Panoptic-15 poses to draw synthetic people from.

    Args:
        poses: (M, 15, 3) world mm, z up, every joint valid (finite).
        source: a short description, for logs.
    """

    def __init__(self, poses: np.ndarray, source: str = "array"):
        poses = np.asarray(poses, dtype=np.float64)
        if poses.ndim != 3 or poses.shape[1:] != (NUM_JOINTS, 3):
            raise DisposeInputError(f"bank poses must have shape (M, 15, 3), got {poses.shape}", field="poses",
                                    fix="pass Panoptic-15 poses in world mm")
        if poses.shape[0] == 0:
            raise DisposeInputError("a pose bank needs at least one pose", field="poses",
                                    fix="pass a non-empty array, or use procedural poses")
        if not np.isfinite(poses).all():
            raise DisposeInputError("bank poses contain NaN or inf", field="poses",
                                    fix="drop incomplete poses before building the bank")
        self.poses = recentre(poses, ROOT)
        self.poses.setflags(write=False)
        self.source = source

    def __len__(self) -> int:
        return int(self.poses.shape[0])

    def __repr__(self) -> str:
        return f"PoseBank({len(self)} poses from {self.source})"

    @staticmethod
    def from_array(poses: np.ndarray) -> "PoseBank":
        """A bank of (M, 15, 3) mm poses."""
        return PoseBank(poses, source="array")

    @staticmethod
    def from_panoptic_files(paths: Sequence[str | Path], cfg: PanopticBankConfig = PanopticBankConfig()) -> "PoseBank":
        """A bank of the complete people in the given ``body3DScene_*.json`` files."""
        paths = [Path(p) for p in paths]
        if cfg.max_files:
            paths = paths[: cfg.max_files]
        poses = [_complete_people(p) for p in paths]
        poses = np.concatenate(poses) if poses else np.zeros((0, NUM_JOINTS, 3))
        if poses.shape[0] == 0:
            raise DisposeInputError(f"no complete person in {len(paths)} Panoptic files", field="bodies",
                                    fix="point to hdPose3d_stage1_coco19 folders with ground truth")
        return PoseBank(poses, source=f"{len(paths)} Panoptic files")

    @staticmethod
    def from_panoptic(data_root: str | Path, cfg: PanopticBankConfig = PanopticBankConfig()) -> "PoseBank":
        """A bank of every complete person under ``data_root/panoptic/<seq>/hdPose3d_stage1_coco19/``.

        ``data_root`` may also be the ``panoptic`` folder itself.
        """
        root = Path(data_root)
        base = root / "panoptic" if (root / "panoptic").is_dir() else root
        paths = sorted(base.glob(PANOPTIC_GT_GLOB))
        if not paths:
            raise DisposeInputError(f"no Panoptic ground truth under {base}", file=base, field="data_root",
                                    fix=f"pass the data root holding panoptic/{PANOPTIC_GT_GLOB}")
        return PoseBank.from_panoptic_files(paths, cfg)

    def sample_local(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """(n, 15, 3) mm poses drawn with replacement, root above the origin, heights kept."""
        return self.poses[rng.integers(0, len(self), size=n)].copy()

    def sample(self, rng: np.random.Generator, n: int, *, area_mm: tuple[float, float] = (4000.0, 4000.0),
               center_mm: tuple[float, float] = (0.0, 0.0), min_root_distance_mm: float = 0.0) -> np.ndarray:
        """(n, 15, 3) mm poses with random yaw and floor position (see
        :func:`~dispose.data.synthetic.placement.place_people`)."""
        return place_people(rng, self.sample_local(rng, n), area_mm=area_mm, center_mm=center_mm,
                            min_root_distance_mm=min_root_distance_mm)
