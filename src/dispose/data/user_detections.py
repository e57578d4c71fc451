"""A user's detection folder -> frames, whatever detector wrote it.

Supported layouts (see docs/formats.md), detected from the folder's content:

- ``coco``: one COCO keypoint-results JSON per camera, named after the camera
  (``<camera name>.json`` or ``<view index>.json``), ``image_id`` = frame index.
- ``body25``: one 4D-Association BODY25 text file per camera (``<name>.txt`` or
  ``<index>.txt``); file frame i is frame ``first_frame + i``; people are assembled
  by part-affinity grouping.
- ``voxelpose``: a ``pred_*.pkl`` with keys ``"{view}_{frame}"``.
- ``openpose``: OpenPose ``--write_json`` output, one folder per camera (``<name>/`` or ``<index>/``)
  of per-frame ``*_keypoints.json`` files, the frame index in each file's name; or EasyMocap's ``annots``
  folders of the same shape (``<frame:06d>.json``).
"""
from __future__ import annotations

import warnings
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from dispose.checks import check_choice
from dispose.data.body25 import read_body25
from dispose.data.coco import read_coco_detections
from dispose.data.frame_gaps import index_step
from dispose.data.frames import Frame, ViewDetections, index_span
from dispose.data.openpose_json import frame_files, holds_frame_files, read_openpose_folders
from dispose.data.paf_grouping import PafGroupingConfig, group_body25
from dispose.data.skeletons import to_face5, to_panoptic15
from dispose.data.voxelpose_pkl import read_voxelpose_predictions
from dispose.errors import DisposeInputError
from dispose.fileio import file_stats
from dispose.geometry import Cameras, triangulate

LAYOUTS = ("auto", "coco", "body25", "voxelpose", "openpose")


def _view_ids(cams: Cameras, view_ids: Sequence[int] | None) -> list[int]:
    """Each camera's index in the full rig (``view_ids``; default 0..V-1): the names of index-named files."""
    ids = list(range(cams.num_views)) if view_ids is None else [int(v) for v in view_ids]
    if len(ids) != cams.num_views:
        raise DisposeInputError(f"{len(ids)} view ids for {cams.num_views} cameras", field="view_ids",
                                fix="give one rig index per camera")
    return ids


def _file_namings(cams: Cameras, view_ids: Sequence[int] | None) -> tuple[list[str], list[str]]:
    """The two per-camera file namings: by camera name, and by the camera's index in the full rig."""
    return list(cams.names), [str(v) for v in _view_ids(cams, view_ids)]


def _per_camera_files(directory: Path, cams: Cameras, suffix: str, view_ids: Sequence[int] | None = None
                      ) -> list[Path] | None:
    for names in _file_namings(cams, view_ids):
        files = [directory / f"{n}{suffix}" for n in names]
        if all(f.is_file() for f in files):
            return files
    return None


def _per_camera_folders(directory: Path, cams: Cameras, view_ids: Sequence[int] | None = None) -> list[Path] | None:
    """One folder of JSON files per camera (OpenPose layout), by camera name or index; None if some lack one."""
    for names in _file_namings(cams, view_ids):
        folders = [directory / n for n in names]
        if all(holds_frame_files(f) for f in folders):
            return folders
    return None


def _looks_like_detections(path: Path) -> bool:
    """Whether a file starts as a detection file does: a COCO results list (``[``), a BODY25 text file
    (a number); e.g. a ``meta.json`` object or a README does not."""
    try:
        with open(path, "rb") as f:
            head = f.read(64).lstrip()
    except OSError:
        return False
    return head[:1] == b"[" if path.suffix == ".json" else head[:1].isdigit()


def warn_unused_files(directory: Path, files: Sequence[Path]) -> None:
    """Warn when the folder holds per-camera files (of the used files' suffix) that no camera of the
    calibration reads: the rig and the detections may not belong together. Beside index-named files
    (``0.txt``, ``1.txt``, ...) only index-named ones count; beside camera-named ones, every file that
    looks like a detection file (:func:`_looks_like_detections`)."""
    suffix = files[0].suffix
    by_index = all(f.stem.isdigit() for f in files)
    used = {f.name for f in files}
    extra = [f.name for f in directory.glob(f"*{suffix}") if f.name not in used
             and (f.stem.isdigit() or (not by_index and _looks_like_detections(f)))]
    extra = sorted(extra, key=lambda name: (not name.split(".")[0].isdigit(), len(name), name))
    if extra:
        warnings.warn(f"{directory}: detection file(s) {extra[:5]} have no camera in the calibration "
                      f"({len(files)} cameras): they are not used; check that the calibration is the rig "
                      "the detections were made with (predict: --cameras picks a subset)", stacklevel=3)


def warn_unused_folders(directory: Path, folders: Sequence[Path]) -> None:
    """Warn when the folder holds OpenPose JSON folders that no camera of the calibration reads
    (:func:`warn_unused_files` for the per-camera folder layout)."""
    used = {f.name for f in folders}
    extra = sorted(d.name for d in directory.iterdir() if d.name not in used and holds_frame_files(d))
    if extra:
        warnings.warn(f"{directory}: OpenPose / EasyMocap folder(s) {extra[:5]} have no camera in the calibration "
                      f"({len(folders)} cameras): they are not used; check that the calibration is the rig "
                      "the detections were made with (predict: --cameras picks a subset)", stacklevel=3)


def detect_layout(directory: Path, cams: Cameras, view_ids: Sequence[int] | None = None) -> str:
    """The layout of a detection folder (one of :data:`LAYOUTS` except ``auto``)."""
    if not directory.is_dir():
        what = "is a file, not a folder" if directory.exists() else "does not exist"
        raise DisposeInputError(f"detections folder {what}", file=directory, field="--detections",
                                fix="pass the folder holding one detection file per camera")
    pickles = sorted(directory.glob("pred_*.pkl"))
    coco, body25 = (_per_camera_files(directory, cams, s, view_ids) for s in (".json", ".txt"))
    openpose = _per_camera_folders(directory, cams, view_ids)
    found = [what for what, there in (("a VoxelPose pickle (" + ", ".join(p.name for p in pickles[:2]) + ")",
                                       pickles), ("COCO (.json) files for every camera", coco),
                                      ("BODY25 (.txt) files for every camera", body25),
                                      ("OpenPose / EasyMocap JSON folders for every camera", openpose)) if there]
    if len(found) > 1:
        raise DisposeInputError(f"the folder holds {' and '.join(found)}: which detector's should be read?",
                                file=directory, field="--detections",
                                fix="keep one detector's files per folder")
    if pickles:
        return "voxelpose"
    if coco:
        return "coco"
    if body25:
        return "body25"
    if openpose:
        return "openpose"
    raise DisposeInputError(_missing_files_message(directory, cams, view_ids), file=directory, field="--detections",
                            fix="put one COCO JSON (<camera>.json) or BODY25 text file (<camera>.txt) per camera "
                                "there (named after the calibration's cameras or 0, 1, ...), a folder of OpenPose "
                                "or EasyMocap JSON files per camera (<camera>/), or a VoxelPose pred_*.pkl")


def check_first_frame(first_frame: int, layout: str, directory: str | Path) -> None:
    """``--first-frame`` numbers the lines of BODY25 text files: an error for a ``layout`` whose files give
    each frame's index themselves."""
    if first_frame and layout != "body25":
        raise DisposeInputError(f"--first-frame numbers the lines of BODY25 text files; these are {layout} files, "
                                "which give each frame's index themselves", file=directory,
                                field="--first-frame", fix="drop --first-frame")


BODY25_NUMBERING = ("BODY25 files number their lines from 0, or from --first-frame (e.g. --first-frame 300 for "
                    "Shelf's test-frame files)")


def range_coverage_note(found: Sequence[Frame], span: range | None, text: str, layout: str,
                        first_frame: int = 0) -> str | None:
    """A line for a ``--frames`` range (``span``, as the user wrote it: ``text``) of which only some frames
    have detections (None when all have, or none: see :func:`no_frames_in_range`); it names the BODY25
    numbering when BODY25 files were read without ``--first-frame``."""
    if span is None or not found or len(found) >= len(span):
        return None
    hint = f"; {BODY25_NUMBERING}" if layout == "body25" and not first_frame else ""
    return f"--frames {text}: {len(found)} of its {len(span)} frames have detections ({index_span(found)}){hint}"


def no_frames_in_range(text: str, held: Sequence[Frame], directory: str | Path, layout: str) -> DisposeInputError:
    """The error for a ``--frames`` range without any frame with detections; ``held``: the frames the files
    hold (their range is named)."""
    where = f" (the files hold frames {index_span(held)})" if held else ""
    fix = "give a range of the detection files' frame indices"
    return DisposeInputError(f"no frame with detections in --frames {text}{where}", file=directory, field="--frames",
                             fix=fix + (f"; {BODY25_NUMBERING}" if layout == "body25" else ""))


def detection_files(directory: str | Path, cams: Cameras, view_ids: Sequence[int] | None = None,
                    layout: str | None = None) -> list[Path]:
    """The files of a detection folder that :func:`load_user_frames` reads for the rig ``cams``
    (one per camera, or the VoxelPose pickle); other files in the folder are not read."""
    directory = Path(directory)
    layout = layout or detect_layout(directory, cams, view_ids)
    if layout == "voxelpose":
        return sorted(directory.glob("pred_*.pkl"))[:1]
    if layout == "openpose":
        return [f for folder in _per_camera_folders(directory, cams, view_ids)
                for f in frame_files(folder)]
    return _per_camera_files(directory, cams, ".json" if layout == "coco" else ".txt", view_ids) or []


def detection_file_stats(directory: str | Path, cams: Cameras, view_ids: Sequence[int] | None = None,
                         full_paths: bool = False) -> list[list]:
    """:func:`~dispose.fileio.file_stats` of the files :func:`detection_files` names, by file name (or full
    path), what runs store to notice later edits. An OpenPose folder (one file per frame, maybe 100k) is
    summed up in one entry per camera: ``["<folder>/ (<count> files)", total bytes, newest mtime_ns of
    its files and of the folder itself]`` (a file replaced by one of the same size with an older time goes
    unnoticed)."""
    directory = Path(directory)
    layout = detect_layout(directory, cams, view_ids)
    if layout != "openpose":
        files = detection_files(directory, cams, view_ids, layout)
        return file_stats(files, [str(f) if full_paths else f.name for f in files])
    out = []
    for folder in _per_camera_folders(directory, cams, view_ids):
        stats = []
        for f in frame_files(folder):
            try:
                stats.append(f.stat())
            except FileNotFoundError:  # deleted meanwhile
                pass
        # the folder's own time changes when a file is added, removed or renamed (a renamed frame keeps its size)
        newest = max([folder.stat().st_mtime_ns] + [st.st_mtime_ns for st in stats])
        out.append([f"{folder if full_paths else folder.name}/ ({len(stats)} files)",
                    sum(st.st_size for st in stats), newest])
    return out


def _camera_entry_present(directory: Path, name: str, suffix: str) -> bool:
    """Whether camera ``name``'s detection file ``<name><suffix>`` is there ("/": its OpenPose frame folder)."""
    return holds_frame_files(directory / name) if suffix == "/" else (directory / f"{name}{suffix}").is_file()


def _missing_files_message(directory: Path, cams: Cameras, view_ids: Sequence[int] | None) -> str:
    """Which per-camera files are missing, for the naming and suffix that came closest; when most are
    missing but two or more cameras have files, how to use only those (``--cameras``)."""
    best = None
    for suffix in (".json", ".txt", "/"):  # "/": a folder of OpenPose JSON files
        for names in _file_namings(cams, view_ids):
            missing = [f"{n}{suffix}" for n in names if not _camera_entry_present(directory, n, suffix)]
            if best is None or len(missing) < len(best[0]):
                best = (missing, names, suffix)
    missing, names, suffix = best
    if len(missing) < cams.num_views:
        found = [cam for cam, n in zip(cams.names, names) if f"{n}{suffix}" not in missing]
        hint = (f"; to use only the cameras that have files, pass --cameras {','.join(found)}"
                if len(found) >= 2 and len(missing) > len(found) else "")
        what = "OpenPose / EasyMocap JSON folder(s)" if suffix == "/" else "detection file(s)"
        return f"missing {what} {missing} (the calibration has cameras {list(cams.names)}){hint}"
    return (f"no detection files for cameras {list(cams.names)}{_case_hint(directory, cams, view_ids)}"
            f"{_other_folders_hint(directory, cams)}")


def _other_folders_hint(directory: Path, cams: Cameras) -> str:
    """A sentence when the folder holds per-frame JSON folders under names no camera has (Pose2Sim's
    ``cam01_json``): they are matched to the cameras by name or index only."""
    folders = sorted(d.name for d in directory.iterdir() if holds_frame_files(d)) if directory.is_dir() else []
    if not folders:
        return ""
    shown = ", ".join(f"{n}/" for n in folders[:4]) + (", ..." if len(folders) > 4 else "")
    return (f"; the folder has frame folders {shown}, which no camera's name or index matches: rename them after the "
            f"calibration's cameras ({', '.join(f'{n}/' for n in cams.names[:4])}{', ...' if cams.num_views > 4 else ''})"
            f" or 0/, 1/, ... in the calibration's camera order")


def _case_hint(directory: Path, cams: Cameras, view_ids: Sequence[int] | None) -> str:
    """A sentence when the folder holds the cameras' files under other upper/lower case (``0.JSON``):
    file names are matched exactly."""
    wanted = {f"{n}{suffix}".lower() for names in _file_namings(cams, view_ids) for n in names
              for suffix in (".json", ".txt")}
    other = sorted(f.name for f in directory.iterdir() if f.is_file() and f.name.lower() in wanted)
    return (f"; the folder has {other[:3]}{'...' if len(other) > 3 else ''} in other upper/lower case: rename them "
            "(names and the .json / .txt suffix are matched exactly)" if other else "")


# ours: detections whose keypoints all lie within this many pixels of the origin look normalised to [0, 1]
NORMALISED_COORD_LIMIT = 1.5
# ours: keypoints further than this fraction of the image size outside it mean the wrong camera or image size
OUTSIDE_IMAGE_FRACTION = 0.5
# ours: confidences above this are not in [0, 1] (heatmap maxima may overshoot 1 a little)
MAX_SCORE = 1.5


def check_detection_ranges(frames: Sequence[Frame], cams: Cameras, source: Path | str, stacklevel: int = 3) -> None:
    """Warn when a camera's detections look like another convention than pixels and [0, 1] scores.

    Per camera, over all frames: keypoints (score > 0) that never exceed
    :data:`NORMALISED_COORD_LIMIT` are normalised coordinates; keypoints far outside the image
    (:data:`OUTSIDE_IMAGE_FRACTION`) mean swapped camera files or a wrong image size; scores above
    :data:`MAX_SCORE` are percentages or logits; negative scores are read as missing joints. Each is a
    warning naming the camera, not an error (a detector may legitimately report a few such points).
    """
    for v, name in enumerate(cams.names):
        pts = [f.views[v].poses.reshape(-1, 3) for f in frames if len(f.views[v].poses)]
        if not pts:
            continue
        pts = np.concatenate(pts)
        if (pts[:, 2] < 0).any():
            warnings.warn(f"{source}: camera '{name}': some keypoint scores are negative; dispose reads a score "
                          "<= 0 as a missing joint (expected confidences in [0, 1])", stacklevel=stacklevel)
        seen = pts[pts[:, 2] > 0]
        if not len(seen):
            continue
        W, H = cams.image_size[v].tolist()
        if np.abs(seen[:, :2]).max() <= NORMALISED_COORD_LIMIT < min(W, H):
            warnings.warn(f"{source}: camera '{name}': every keypoint lies within {NORMALISED_COORD_LIMIT} px of "
                          "the image origin: normalised coordinates? dispose expects pixels of the original image",
                          stacklevel=stacklevel)
        margin = OUTSIDE_IMAGE_FRACTION * np.array([W, H])
        outside = ((seen[:, :2] < -margin) | (seen[:, :2] > np.array([W, H]) + margin)).any(1).mean()
        if outside > OUTSIDE_IMAGE_FRACTION:
            warnings.warn(f"{source}: camera '{name}': {100 * outside:.0f} % of the keypoints lie far outside its "
                          f"{W:g} x {H:g} image: wrong camera order, camera names or image size?",
                          stacklevel=stacklevel)
        if seen[:, 2].max() > MAX_SCORE:
            warnings.warn(f"{source}: camera '{name}': keypoint scores reach {seen[:, 2].max():g}; dispose expects "
                          "confidences in [0, 1] (divide percentages by 100)", stacklevel=stacklevel)


# ours (check_camera_frames): a camera with detections in at least this many frames, less than half of which
# also have detections in another camera, numbers its frames differently from the others, unless its
# detections are sporadic: in fewer than FRAME_OVERLAP_MIN_DENSITY of the frames of their own span (on the
# run's frame grid), as the false detections of an empty scene (a helper's empty work cell warned for every
# camera); an offset file of a recording of people has detections in most of its frames
FRAME_OVERLAP_MIN_FRAMES = 5
FRAME_OVERLAP_SHARE = 0.5
FRAME_OVERLAP_MIN_DENSITY = 0.5


def _fills_its_span(indices: np.ndarray, step: int) -> bool:
    """Whether frame ``indices`` (non-empty) fill at least ``FRAME_OVERLAP_MIN_DENSITY`` of the grid frames
    (``step``) from their first to their last (not sporadic)."""
    return len(indices) >= FRAME_OVERLAP_MIN_DENSITY * ((indices.max() - indices.min()) // step + 1)


def _index_span(indices: Sequence[int]) -> str:
    return f"{min(indices)}..{max(indices)}"


def check_camera_frames(frames: Sequence[Frame], cams: Cameras, source: Path | str, stacklevel: int = 3,
                        filtered: bool = False) -> None:
    """Warn when a camera has no detection in any frame while others have, and when a camera's
    frames with detections mostly are frames no other camera has detections in (its file counts
    frames from another start: frames are matched across cameras by their index alone).
    ``filtered``: the frames are a chosen range or score-thresholded (the warning says they may be why)."""
    if cams.num_views < 2 or not frames:
        return
    has = np.array([[len(v.poses) > 0 for v in f.views] for f in frames], bool)
    if not has.any() or has.shape[1] != cams.num_views:
        return
    index = np.array([f.index for f in frames])
    step = index_step(index.tolist())  # the run's frame grid
    for v, name in enumerate(cams.names):
        others = np.delete(has, v, axis=1).any(1)
        if not has[:, v].any():
            cause = " (or did --frames / --min-score remove them?)" if filtered else ""
            warnings.warn(f"{source}: camera '{name}' has no detection in any frame, the other cameras have some: "
                          f"is its file empty, or written for another camera{cause}?", stacklevel=stacklevel)
        elif has[:, v].sum() >= FRAME_OVERLAP_MIN_FRAMES and others.any() and \
                (has[:, v] & others).sum() < FRAME_OVERLAP_SHARE * has[:, v].sum() and \
                _fills_its_span(index[has[:, v]], step):
            warnings.warn(f"{source}: camera '{name}' has detections in frames {_index_span(index[has[:, v]])}, but "
                          f"only {int((has[:, v] & others).sum())} of those {int(has[:, v].sum())} frames have "
                          f"detections in another camera (frames {_index_span(index[others])}): frames are matched "
                          "across cameras by index (COCO image_id, BODY25 line), so its file must number the same "
                          "frames as the others'", stacklevel=stacklevel)


# ours (torso_length_estimate): the scale check when nobody is found. A detection pair of two cameras
# counts when its neck and mid-hip reproject within this many px in both views (a pair of two people
# rarely fits both joints' epipolar lines), over at most this many frames and camera pairs
SCALE_PAIR_MAX_PX = 8.0
SCALE_MAX_FRAMES = 20
SCALE_MAX_CAMERA_PAIRS = 10
SCALE_MIN_PAIRS = 3
SCALE_MAX_DETECTIONS = 30  # per view, the highest-scoring (the pairs grow with its square; chance fits too)
TYPICAL_TORSO_MM = 500.0  # neck to mid-hip of an adult, roughly
# ours (scale_hint): a size factor within this ratio of a power of 10 is read as a unit mix-up (cm, m)
SCALE_UNIT_TOLERANCE = 1.5


def torso_length_estimate(frames: Sequence[Frame]) -> float | None:
    """Median neck-to-mid-hip distance, in the calibration's length unit, of the detection pairs of two
    cameras that triangulate consistently (both joints within ``SCALE_PAIR_MAX_PX`` in both views);
    None with fewer than ``SCALE_MIN_PAIRS`` such pairs. Triangulation is blind to the unit of ``t``
    (scaling every ``t`` scales the whole reconstruction), so ~500 means millimetres, ~50 centimetres,
    ~0.5 metres."""
    lengths = []
    for f in frames[:SCALE_MAX_FRAMES]:
        seen = [v for v, d in enumerate(f.views) if d.num_detections]
        pairs = [(a, b) for i, a in enumerate(seen) for b in seen[i + 1:]][:SCALE_MAX_CAMERA_PAIRS]
        for a, b in pairs:
            da, db = (np.asarray(f.views[v].poses)[:, [0, 2]] for v in (a, b))  # (N, 2, 3) neck, mid-hip
            da, db = (x[(x[..., 2] > 0).all(1)] for x in (da, db))
            da, db = (x[np.argsort(-x[..., 2].min(1), kind="stable")[:SCALE_MAX_DETECTIONS]] for x in (da, db))
            if not len(da) or not len(db):
                continue
            uv = np.stack([np.repeat(da[:, None], len(db), 1), np.repeat(db[None], len(da), 0)])  # (2, Na, Nb, 2, 3)
            cams = f.cameras.subset([a, b])
            uv_t = torch.as_tensor(uv[..., :2], dtype=cams.dtype)
            pts = triangulate(cams, uv_t).points  # (Na, Nb, 2, 3)
            proj, depth = cams.project(pts)
            err = (proj - uv_t).norm(dim=-1).amax(dim=(0, -1))  # (Na, Nb)
            ok = (err < SCALE_PAIR_MAX_PX) & (depth > 0).all(0).all(-1)
            lengths += (pts[..., 0, :] - pts[..., 1, :]).norm(dim=-1)[ok].tolist()
    return float(np.median(lengths)) if len(lengths) >= SCALE_MIN_PAIRS else None


def _number(x: float) -> str:
    """``x`` for a sentence: 3 significant digits, whole numbers from 100 on (1090, not 1.09e+03)."""
    return f"{x:.0f}" if x >= 100 else f"{x:.3g}"


# ours (extent_hint): keypoints of images at another resolution than the calibration's K (e.g. downscaled by 2)
# all lie in the top-left part of the image: every camera's keypoints within this share of its width and height,
# over at least EXTENT_MIN_DETECTIONS detections of each, is named in the "nobody / few people found" warnings
# (a hint there only: those warnings have fired already)
EXTENT_SHARE = 0.6
EXTENT_MIN_DETECTIONS = 10


def extent_hint(frames: Sequence[Frame]) -> str:
    """A sentence for the "nobody / few people found" warnings when every camera's keypoints lie within the
    top-left :data:`EXTENT_SHARE` of its image; "" otherwise (or with too few detections to tell)."""
    if not frames:
        return ""
    V = frames[0].num_views
    reach, count = np.zeros((V, 2)), np.zeros(V, np.int64)
    for f in frames:
        if f.num_views != V:
            continue
        size = f.cameras.image_size.cpu().numpy()
        for v, view in enumerate(f.views):
            poses = np.asarray(view.poses)
            seen = poses[..., 2] > 0
            if seen.any():
                reach[v] = np.maximum(reach[v], poses[seen][:, :2].max(0) / size[v])
                count[v] += poses.shape[0]
    if not (count >= EXTENT_MIN_DETECTIONS).all() or not (reach <= EXTENT_SHARE).all():
        return ""
    share = 100 * float(reach.max())
    return (f"; every camera's keypoints lie within the top-left {share:.0f} % of its image: were the detections "
            "made on downscaled images (another resolution than the calibration's K)? Scale the keypoints to the "
            "calibration's image size")


def calibration_hints(frames: Sequence[Frame]) -> str:
    """The sentences the "nobody / few people found" warnings add for ``frames``: :func:`scale_hint` of their
    people's size and :func:`extent_hint` of their keypoints (each "" when it sees nothing wrong)."""
    return scale_hint(torso_length_estimate(frames)) + extent_hint(frames)


def scale_hint(torso: float | None) -> str:
    """A sentence for the "nobody found" warning when the people's size (:func:`torso_length_estimate`)
    says that ``t`` is not in millimetres (or the keypoints not in the calibration's pixels); ""
    otherwise. The unit is named when the factor is within :data:`SCALE_UNIT_TOLERANCE` of a power of 10."""
    if torso is None or not torso > 0:
        return ""
    factor = TYPICAL_TORSO_MM / torso  # what t must be multiplied by
    if 1 / 3 < factor < 3:
        return ""
    size = f"{_number(factor)} times smaller" if factor > 1 else f"{_number(1 / factor)} times larger"
    power = 10.0 ** round(float(np.log10(factor)))
    near_power = abs(float(np.log10(factor / power))) < np.log10(SCALE_UNIT_TOLERANCE)
    unit = {10.0: " (centimetres?)", 1000.0: " (metres?)"}.get(power, "") if near_power else ""
    return (f"; the detections triangulate to people {torso:.3g} calibration units from neck to hips, about "
            f"{size} than a person's ~{TYPICAL_TORSO_MM:.0f} mm: the translations look like they are not in "
            f"millimetres{unit}; multiply every t by about {_number(power if near_power else factor)} (or, if t is in "
            "mm, the keypoints are not in the pixels of the calibration's K: another image resolution?)")


# ours (poorly_used_cameras): a camera of which people use a share of the detections (in the frames
# where people were found) below this fraction of the second best-used camera's share does not fit the rest
# of the rig (fitting cameras on Shelf: 0.76-0.90 of their detections, on Panoptic 0.96-1.0; a rescaled K or
# swapped detection files: 0.0-0.2). The second best, not the median: every person needs two cameras, and
# the median camera is itself unused when most of the rig does not fit (3 of 5 cameras with their centres
# given as t: no warning with the median)
UNUSED_CAMERA_RATIO = 0.5
UNUSED_CAMERA_MIN_FRAMES = 5  # ours: ... over at least this many frames with its detections and people found


def poorly_used_cameras(names: Sequence[str], used: np.ndarray, detections: np.ndarray, frames: np.ndarray,
                        people: np.ndarray | None = None) -> list[tuple[str, int, int, float]]:
    """``(name, used, detections, reference share)`` of each camera whose detections people use much less
    than the other cameras': ``used`` of its ``detections`` (V,) in the ``frames`` (V,) where it had
    detections and people were found, a share below :data:`UNUSED_CAMERA_RATIO` x the second best-used
    camera's share, over at least :data:`UNUSED_CAMERA_MIN_FRAMES` frames. ``people``: how many
    people were found in those frames (V,); a camera that most of them use (it sees onlookers the
    others do not) is not named: its used detections are also below the ratio of the reference share."""
    used = np.asarray(used, float)
    share = used / np.maximum(np.asarray(detections, float), 1.0)
    counted = np.asarray(frames) >= UNUSED_CAMERA_MIN_FRAMES
    if counted.sum() < 2:
        return []
    reference = _second_largest(share[counted])
    low = counted & (share < UNUSED_CAMERA_RATIO * reference)
    if people is not None:
        reach = used / np.maximum(np.asarray(people, float), 1.0)  # share of the people that use the camera
        low &= reach < UNUSED_CAMERA_RATIO * _second_largest(reach[counted])
    return [(n, int(u), int(d), reference) for n, u, d, bad in zip(names, used, detections, low) if bad]


def _second_largest(values: np.ndarray) -> float:
    """The second largest of >= 3 values; of two, their mean (the second largest would be the weaker camera
    itself, which then could never be named)."""
    return float(np.sort(values)[-2]) if len(values) >= 3 else float(np.mean(values))


def unused_cameras_text(bad: Sequence[tuple[str, int, int, float]], done: str = "triangulated") -> str:
    """The warning about the cameras of :func:`poorly_used_cameras` (``done``: what became of the people)."""
    listed = ", ".join(f"{name} ({used} of its {n} detections)" for name, used, n, _ in bad)
    swapped = " (two cameras: are their files swapped?)" if len(bad) == 2 else ""
    return (f"people use few detections of camera(s) {listed}, where the well-used cameras of this rig have "
            f"{100 * bad[0][3]:.0f} % or more of their detections used, so the people are {done} (mostly) without them: unless "
            "that camera sees many people the others do not (e.g. onlookers outside the capture area), check its "
            f"calibration (K, R and t, image size, distortion) and that its detection file is its own{swapped}")


def warn_uneven_body25(seqs: Sequence) -> None:
    """BODY25 files number their frames by line, from the same first frame: files of different lengths
    (one camera's recording cut short, or started later) pair frames of other times, which nothing else
    notices. Warns naming the files whose frame count is not the longest's."""
    counts = [len(s) for s in seqs]
    if len(set(counts)) > 1:
        most = max(counts)
        short = ", ".join(f"{s.path.name} ({n})" for s, n in zip(seqs, counts) if n < most)
        warnings.warn(f"the BODY25 files hold different numbers of frames: {short} against {most} in the others. Each "
                      "file's frames are numbered from the same first frame, so a file that starts later than the "
                      "others pairs frames of other times: give every camera a file over the same frames", stacklevel=3)


def load_user_frames(directory: str | Path, cams: Cameras, layout: str = "auto", min_score: float = 0.0,
                     frames: Sequence[int] | None = None, first_frame: int = 0,
                     grouping: PafGroupingConfig = PafGroupingConfig(),
                     view_ids: Sequence[int] | None = None, index_range: range | None = None) -> list[Frame]:
    """Frames (sorted by index) of a detection folder for the rig ``cams``.

    A frame index present for some cameras only gets empty views for the others.
    ``index_range``: keep only frame indices in it (BODY25 people are grouped for those only).
    ``view_ids``: each camera's index in the full calibration when ``cams`` is a subset of it
    (files named ``<index>.json`` / ``<index>.txt`` and VoxelPose keys use that index); default
    ``0..V-1``.
    """
    directory = Path(directory)
    check_choice(layout, LAYOUTS, "layout", "detection layout")
    if not 0.0 <= min_score <= 1.0:
        raise DisposeInputError(f"the minimum score must lie in [0, 1], got {min_score:g}", field="--min-score",
                                fix="give a detection confidence threshold between 0 and 1")
    if first_frame < 0:
        raise DisposeInputError(f"the first frame index must be >= 0, got {first_frame}", field="--first-frame",
                                fix="give the dataset frame index of the files' first frame")
    if layout == "auto":
        layout = detect_layout(directory, cams, view_ids)
    if layout == "coco":
        files = _per_camera_files(directory, cams, ".json", view_ids)
        names = [f.stem for f in files] if files else _file_namings(cams, view_ids)[1]  # reader names the missing
        per_frame = read_coco_detections(directory, names, min_score=min_score, index_range=index_range)
        if files and view_ids is None:
            warn_unused_files(directory, files)
    elif layout == "openpose":
        folders = _per_camera_folders(directory, cams, view_ids)
        if folders is None:
            raise DisposeInputError(_missing_files_message(directory, cams, view_ids), file=directory,
                                    field="--detections",
                                    fix="one folder of OpenPose (or EasyMocap annots) JSON files per camera")
        if view_ids is None:
            warn_unused_folders(directory, folders)
        per_frame = read_openpose_folders(folders, index_range)
    elif layout == "voxelpose":
        pkl = sorted(directory.glob("pred_*.pkl"))[0]
        per_frame = read_voxelpose_predictions(pkl, _view_ids(cams, view_ids), frames)
    else:
        files = _per_camera_files(directory, cams, ".txt", view_ids)
        if files is None:
            raise DisposeInputError("missing BODY25 files", file=directory, field="--detections",
                                    fix=f"one <camera>.txt per camera {list(cams.names)}")
        if view_ids is None:
            warn_unused_files(directory, files)
        seqs = [read_body25(f, tuple(cams.image_size[v].tolist()), first_frame) for v, f in enumerate(files)]
        warn_uneven_body25(seqs)
        indices = sorted(set().union(*(set(s.frame_indices) for s in seqs)))
        if index_range is not None:
            indices = [f for f in indices if f in index_range]
        per_frame = {}
        for f in indices:
            views = []
            for s in seqs:
                if f not in s.frame_indices:
                    views.append(ViewDetections.empty())
                    continue
                bf = s.frame(f)
                people = group_body25(bf.candidates, bf.pafs, grouping)
                views.append(ViewDetections(poses=to_panoptic15(people, "body25"), candidates=bf.candidates,
                                            pafs=bf.pafs, source_joint_set="body25",
                                            face=to_face5(people, "body25")))
            per_frame[f] = tuple(views)
    if index_range is not None:
        per_frame = {f: v for f, v in per_frame.items() if f in index_range}
    wanted = sorted(per_frame) if frames is None else list(frames)
    missing = [f for f in wanted if f not in per_frame]
    if missing:
        raise DisposeInputError(f"frame(s) {missing[:5]} have no detections", file=directory, field="frames",
                                fix=f"ask for frames among {sorted(per_frame)[:3]}...{sorted(per_frame)[-3:]}")
    out = [Frame(index=int(f), cameras=cams, views=_min_score(per_frame[f], min_score),
                 meta={"detections": layout}) for f in wanted]
    check_detection_ranges(out, cams, directory)
    check_camera_frames(out, cams, directory, filtered=index_range is not None or frames is not None or min_score > 0)
    return out


def _min_score(views: tuple[ViewDetections, ...], min_score: float) -> tuple[ViewDetections, ...]:
    if min_score <= 0:
        return views
    out = []
    for v in views:
        poses = v.poses.copy()
        poses[poses[..., 2] < min_score] = 0.0
        keep = (poses[..., 2] > 0).any(-1)
        face = None
        if v.face is not None:
            face = v.face.copy()
            face[face[..., 2] < min_score] = 0.0
            face = face[keep]
        out.append(ViewDetections(poses=poses[keep], candidates=v.candidates, pafs=v.pafs,
                                  source_joint_set=v.source_joint_set, face=face,
                                  source_index=v.detection_numbers[keep]))
    return tuple(out)
