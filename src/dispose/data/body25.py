"""Reader of the 4D Association OpenPose BODY25 text format (unassigned candidates + PAF scores).

The file is a stream of whitespace-separated numbers::

    skeleton_type(=4 for BODY25)  frame_count
    per frame:
        for each of the 25 BODY25 joint types:
            n  then 3 rows of n numbers: x/(W-1), y/(H-1), score
        for each of the 26 BODY25 limbs A->B (order of dispose.data.skeletons.BODY25.limbs):
            an n_A x n_B matrix of part-affinity scores, row-major

Coordinates are normalised by ``(W - 1, H - 1)``; :func:`read_body25` multiplies
them back into original-image pixels, so it needs the image size. The file does
not store frame indices: frame ``i`` of the file is dataset frame
``first_frame + i`` (the Shelf files start at test frame 300).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dispose.data.skeletons import BODY25
from dispose.errors import DisposeInputError
from dispose.fileio import read_utf8_text

BODY25_SKELETON_TYPE = 4  # 4D Association's SkelType enum value for BODY25
NUM_JOINT_TYPES = BODY25.num_joints  # 25
NUM_LIMBS = len(BODY25.limbs)  # 26


@dataclass(frozen=True)
class Body25Frame:
    """BODY25 evidence of one view and frame.

    Attributes:
        candidates: 25 arrays, one per BODY25 joint type, each (n_j, 3) ``(x_px, y_px, score)``.
        pafs: 26 arrays, one per BODY25 limb A->B, each (n_A, n_B) part-affinity scores.
    """

    candidates: tuple[np.ndarray, ...]
    pafs: tuple[np.ndarray, ...]


@dataclass(frozen=True)
class Body25Sequence:
    """All frames of one camera's BODY25 file; frame ``i`` is dataset frame ``first_frame + i``."""

    path: Path
    frames: tuple[Body25Frame, ...]
    first_frame: int = 0

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def frame_indices(self) -> range:
        return range(self.first_frame, self.first_frame + len(self.frames))

    def frame(self, index: int) -> Body25Frame:
        """The frame with dataset index ``index``; a clear error outside :attr:`frame_indices`."""
        rng = self.frame_indices
        if index not in rng:
            raise DisposeInputError(f"frame {index} is not in this file (it holds frames {rng.start}..{rng.stop - 1})",
                                    file=self.path, field="frame",
                                    fix=f"ask for frames in {rng.start}..{rng.stop - 1} (--frames "
                                        f"{rng.start}:{rng.stop}: its stop is excluded)")
        return self.frames[index - self.first_frame]


def _count(tokens: np.ndarray, pos: int, path: Path, frame: int, field: str) -> int:
    if pos >= tokens.size:
        raise DisposeInputError(f"file ends early in frame {frame}", file=path, field=field,
                                fix="the file is truncated; re-export it")
    value = tokens[pos]
    if not np.isfinite(value) or value < 0 or value != int(value):
        raise DisposeInputError(f"frame {frame}: count must be a non-negative integer, got {value}", file=path,
                                field=field, fix="check that the file is a 4D Association BODY25 export")
    return int(value)


def _take(tokens: np.ndarray, pos: int, n: int, path: Path, frame: int, field: str, first_bad: int
          ) -> np.ndarray:
    if pos + n > tokens.size:
        raise DisposeInputError(f"file ends early in frame {frame} (needs {n} numbers at token {pos}, "
                                f"has {tokens.size - pos})", file=path, field=field,
                                fix="the file is truncated; re-export it")
    if pos <= first_bad < pos + n:
        raise DisposeInputError(f"frame {frame}: NaN or inf values", file=path, field=field,
                                fix="re-export the detections")
    return tokens[pos:pos + n]


def parse_body25_tokens(tokens: np.ndarray, image_size: tuple[float, float], path: Path = Path("<tokens>")
                        ) -> list[Body25Frame]:
    """Parse a flat token array of a BODY25 file (see the module docstring) into frames.

    Args:
        tokens: (T,) float64 numbers of the whole file.
        image_size: ``(W, H)`` of the camera, pixels.
        path: shown in error messages.
    """
    if tokens.size < 2:
        raise DisposeInputError("file is empty or has no header", file=path, field="header",
                                fix="the file must start with the skeleton type and the frame count")
    if tokens[0] != BODY25_SKELETON_TYPE:
        raise DisposeInputError(f"skeleton type {tokens[0]:g} is not BODY25 ({BODY25_SKELETON_TYPE})", file=path,
                                field="skeleton_type", fix="export OpenPose BODY25 detections")
    num_frames = _count(tokens, 1, path, -1, "frame_count")
    scale = np.array([image_size[0] - 1, image_size[1] - 1, 1.0])
    bad = np.flatnonzero(~np.isfinite(tokens))
    first_bad = int(bad[0]) if bad.size else tokens.size  # index of the first NaN/inf token
    pos, frames = 2, []
    for f in range(num_frames):
        cands = []
        for j in range(NUM_JOINT_TYPES):
            n = _count(tokens, pos, path, f, f"joint {j} count")
            block = _take(tokens, pos + 1, 3 * n, path, f, f"joint {j} candidates", first_bad)
            cands.append(block.reshape(3, n).T * scale)
            pos += 1 + 3 * n
        pafs = []
        for k, (a, b) in enumerate(BODY25.limbs):
            na, nb = len(cands[a]), len(cands[b])
            pafs.append(_take(tokens, pos, na * nb, path, f, f"paf {k} ({a}->{b})", first_bad).reshape(na, nb).copy())
            pos += na * nb
        frames.append(Body25Frame(candidates=tuple(cands), pafs=tuple(pafs)))
    if pos != tokens.size:
        raise DisposeInputError(f"{tokens.size - pos} numbers left after the {num_frames} frames the header "
                                "announces", file=path, field="frame_count",
                                fix="check the frame count and the per-joint counts")
    return frames


def read_body25(path: str | Path, image_size: tuple[float, float], first_frame: int = 0) -> Body25Sequence:
    """Read one camera's BODY25 file into pixel candidates and PAF matrices.

    Args:
        path: the text file.
        image_size: ``(W, H)`` of that camera in pixels (coordinates are stored divided by W-1, H-1).
        first_frame: dataset index of the file's first frame (300 for the Shelf files).
    """
    path = Path(path)
    if not path.is_file():
        raise DisposeInputError("BODY25 detection file not found", file=path, fix="check the path")
    text = read_utf8_text(path, fix="save it as UTF-8 (plain ASCII numbers)")
    try:
        tokens = np.array(text.split(), dtype=np.float64)
    except ValueError as exc:
        raise DisposeInputError(f"contains a non-numeric token ({exc})", file=path, field="tokens",
                                fix="the file must hold whitespace-separated numbers only") from None
    return Body25Sequence(path=path, frames=tuple(parse_body25_tokens(tokens, image_size, path)),
                          first_frame=first_frame)


def write_body25(path: str | Path, frames: list[Body25Frame], image_size: tuple[float, float]) -> None:
    """Write frames in the same text format (used for tests and conversions)."""
    scale = np.array([image_size[0] - 1, image_size[1] - 1, 1.0])
    lines = [f"{BODY25_SKELETON_TYPE}\t{len(frames)}"]
    for fr in frames:
        for c in fr.candidates:
            lines.append(str(len(c)))
            rows = (np.asarray(c, dtype=np.float64).reshape(-1, 3) / scale).T
            lines.extend(" ".join(f"{x:.9g}" for x in row) for row in rows)
        for m in fr.pafs:
            lines.extend(" ".join(f"{x:.9g}" for x in row) for row in np.atleast_2d(m))
    Path(path).write_text("\n".join(lines) + "\n")
