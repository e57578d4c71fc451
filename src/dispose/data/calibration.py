"""Camera calibration readers: VoxelPose, CMU Panoptic, 4D Association, EasyMocap, Anipose / Pose2Sim TOML,
and the native format.

Every reader returns :class:`~dispose.geometry.Cameras` in the project's
conventions: world **millimetres**, world **z up** where the dataset defines an
up axis, ``x_cam = R X + t`` (world to camera), OpenCV distortion
``(k1, k2, p1, p2, k3, k4, k5, k6)``, image sizes ``(W, H)`` in pixels. The file
formats and their units are documented in ``docs/formats.md``.

>>> import torch
>>> from dispose.geometry import Cameras
>>> cams = Cameras.from_lookat(torch.tensor([[0., -3000., 1500.]]), torch.tensor([[0., 0., 1000.]]),
...                            1000., (1000, 800), names=("a",))
>>> import tempfile, pathlib
>>> path = pathlib.Path(tempfile.mkdtemp()) / "cams.json"
>>> write_native_calibration(cams, path)
>>> bool(torch.allclose(load_calibration(path).R, cams.R))
True
"""
from __future__ import annotations

import inspect
import json
import reprlib
import warnings
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
from scipy.spatial.transform import Rotation

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the same parser as the package tomli (a dependency there)
    import tomli as tomllib

from dispose.checks import check_choice, first_text_or_bool
from dispose.data.opencv_yaml import number, read_opencv_yaml
from dispose.errors import DisposeInputError, listed_names
from dispose.fileio import atomic_write_text, file_stats, read_json, read_utf8_text
from dispose.geometry import Cameras
from dispose.geometry.cameras import ROTATION_TOLERANCE, ImageSizeEstimatedWarning, intrinsics_problem, rotation_error
from dispose.geometry.rig import camera_span_mm

NATIVE_FORMAT = "dispose.cameras"
NATIVE_VERSION = 1

# Unit conversions to the project's millimetres.
CM_TO_MM = 10.0  # CMU Panoptic calibrations and poses are in cm
M_TO_MM = 1000.0  # 4D Association RT and Shelf/Campus actorsGT.mat are in metres

# CMU Panoptic world is y-down (floor at y = 0, people at negative y). The
# release remaps (x, y, z) -> (x, z, -y) so that z is up: X_new = M X_old.
PANOPTIC_TO_ZUP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])

# Camera setups of the paper (HD panel 0, node ids); release: PANOPTIC_CAM_CONFIGURATIONS.
_CMU0_ORDER = (3, 6, 12, 13, 23, 10, 16)
PANOPTIC_SETUPS: dict[str, tuple[str, ...]] = {
    "CMU0": tuple(f"00_{n:02d}" for n in _CMU0_ORDER[:5]),
    **{f"CMU0({k})": tuple(f"00_{n:02d}" for n in _CMU0_ORDER[:k]) for k in (3, 4, 5, 6, 7)},
    "CMU1": tuple(f"00_{n:02d}" for n in (1, 2, 3, 4, 6, 7, 10)),
    "CMU2": tuple(f"00_{n:02d}" for n in (12, 16, 18, 19, 22, 23, 30)),
    "CMU3": tuple(f"00_{n:02d}" for n in (10, 12, 16, 18)),
    "CMU4": tuple(f"00_{n:02d}" for n in (6, 7, 10, 12)),
}

# Camera-entry keys that only one of the two {"cameras": [...]} layouts uses (format detection).
NATIVE_ONLY_KEYS = ("image_size", "dist")
PANOPTIC_ONLY_KEYS = ("resolution", "distCoef", "type", "panel", "node")

SUPPORTED_FORMATS = (
    f"native ({{'format': '{NATIVE_FORMAT}', ...}})",
    "VoxelPose (keys '0'..; R, T, fx, fy, cx, cy, k, p)",
    "CMU Panoptic ({'cameras': [{name, K, distCoef, R, t, resolution}]})",
    "4D Association (keys '0'..; K, RT, imgSize)",
    "EasyMocap (intri.yml + extri.yml: names, K_<name>, dist_<name>, R_<name> or Rot_<name>, T_<name>)",
    "Anipose / aniposelib / Pose2Sim TOML ([cam_N] tables: name, size, matrix, distortions, rotation, "
    "translation)",
)

# Units of the formats that do not fix one (option `units`): file unit -> mm factor.
CALIBRATION_UNITS = {"mm": 1.0, "cm": CM_TO_MM, "m": M_TO_MM}
EASYMOCAP_UNITS = "m"  # EasyMocap's documentation: "The metric of T must be meter in all of our codes"
EASYMOCAP_FILES = ("intri.yml", "extri.yml")  # the two files EasyMocap writes in one folder
EASYMOCAP_STEMS = ("intri", "extri")
YAML_SUFFIXES = (".yml", ".yaml")
# EasyMocap's per-camera keys that dispose reads (<prefix>_<name>); "D" is the distortion's name in EasyVolcap and
# newer EasyMocap writers (EasyMocap's read_camera falls back to it when dist_ is missing)
EASYMOCAP_INTRI_PREFIXES = ("K", "dist", "D", "H", "W")
# A TOML calibration (Anipose, Pose2Sim) is in its board's units, which the file does not state. Without the
# `units` option, a rig whose camera centres span less than this many file units is taken as metres, a wider
# one as millimetres: human-scale rigs span ~1-100 m, i.e. 1-100 in metres and 1000-100000 in mm (a rig under
# 300 mm would capture nobody, one over 300 m any stadium); centimetres cannot be told and need the option.
TOML_METRE_SPAN_LIMIT = 300.0


class CalibrationUnitsGuessedWarning(UserWarning):
    """A calibration's length unit was guessed from the size of the rig (the file does not state it)."""



# ----------------------------------------------------------------------------- helpers
def _load_json(path: Path) -> Any:
    if path.is_dir():
        raise DisposeInputError("is a folder, not a calibration file", file=path, fix="pass the calibration JSON file")
    if not path.is_file():
        raise DisposeInputError("calibration file not found", file=path, fix="pass an existing JSON file")
    return read_json(path, fix="pass a JSON calibration file")


def _array(value: Any, shape: tuple[int, ...], path: Path, field: str) -> np.ndarray:
    """``value`` as a finite float64 array reshaped to ``shape`` (its size must match); text ("1063.5") and
    booleans are refused (numpy would take them as numbers: a quoted value is often a damaged export)."""
    odd = first_text_or_bool(value)
    if odd is not None:
        raise DisposeInputError(f"expected numbers, got {odd[1]!r:.40}", file=path, field=field,
                                fix="write numbers without quotes (and no true/false)")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise DisposeInputError(f"expected numbers of shape {shape}, got {value!r:.80}", file=path,
                                field=field, fix="write a numeric (nested) list") from None
    if arr.size != int(np.prod(shape)):
        raise DisposeInputError(f"expected {int(np.prod(shape))} numbers (shape {shape}), got shape {arr.shape}",
                                file=path, field=field, fix=f"write a {shape} matrix")
    if not np.isfinite(arr).all():
        raise DisposeInputError("contains NaN or inf", file=path, field=field, fix="write finite numbers")
    return arr.reshape(shape)


def _warn_unread_distortion(entry: Any, read: Sequence[str], path: Path, where: str) -> None:
    """Warn when a camera entry lacks the format's distortion fields ``read`` but holds a key that looks
    like one (e.g. ``distortion`` or ``distCoef`` where the format reads ``dist``): it would be ignored and
    the camera taken without distortion."""
    if not isinstance(entry, dict) or all(k in entry for k in read):
        return
    odd = [k for k in entry if k not in read and "dist" in str(k).lower()]
    if odd:
        warnings.warn(f"{path}: camera '{where}' has no {' / '.join(read)} but a field {odd[0]!r}, which this "
                      f"format does not read: the camera is taken WITHOUT lens distortion (rename the field to "
                      f"{read[0]!r} if it holds the coefficients)", stacklevel=3)


# ours: cameras whose R and t all agree to this are one pose (a file of intrinsics only: rotation and translation 0)
SAME_POSE_TOLERANCE = 1e-9
DIST_SIZES = (0, 4, 5, 8)  # OpenCV distortion vectors this project models (k1 k2 p1 p2 [k3 [k4 k5 k6]])
DIST_FIX = "write a list of 4, 5 or 8 numbers in the OpenCV order k1 k2 p1 p2 k3 k4 k5 k6 (or leave it out: none)"


def _dist_vector(value: Any, path: Path, field: str) -> np.ndarray:
    """An OpenCV distortion list (flat or nested, e.g. ``[[k1, ...]]``) as the (8,) float64 vector.

    12 or 14 coefficients (OpenCV's thin-prism and tilt terms) are taken when those extra terms are 0.
    """
    if not isinstance(value, (list, tuple)):
        raise DisposeInputError(f"must be a list of numbers, got {type(value).__name__} {value!r:.60}", file=path,
                                field=field, fix=DIST_FIX)
    try:
        d = np.asarray(value, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise DisposeInputError(f"must be a flat list of numbers, got {value!r:.80}", file=path, field=field,
                                fix=DIST_FIX) from None
    if d.size in (12, 14) and np.isfinite(d).all() and not d[8:].any():
        d = d[:8]
    if d.size not in DIST_SIZES:
        extra = " (thin-prism and tilt terms are not modelled)" if d.size in (12, 14) else ""
        raise DisposeInputError(f"expected 0, 4, 5 or 8 coefficients, got {d.size}{extra}", file=path, field=field,
                                fix=DIST_FIX)
    return np.concatenate([_array(d, (d.size,), path, field), np.zeros(8 - d.size)])


def _rotation(value: Any, path: Path, field: str) -> np.ndarray:
    R = _array(value, (3, 3), path, field)
    err = float(rotation_error(torch.from_numpy(R)))
    if err > ROTATION_TOLERANCE:
        raise DisposeInputError(f"is not a rotation matrix (|R R^T - I|, |det R - 1| reach {err:.3g})",
                                file=path, field=field,
                                fix="store a proper world-to-camera rotation (orthonormal, det +1)")
    return R


def _get(entry: Any, key: str, path: Path, where: str) -> Any:
    if not isinstance(entry, dict) or key not in entry:
        raise DisposeInputError("missing", file=path, field=f"{where}.{key}",
                                fix=f"add '{key}' to every camera entry")
    return entry[key]


def _intrinsics(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def _select(available: Sequence[str], wanted: Sequence[str] | None, path: Path) -> list[str]:
    if wanted is None:
        return list(available)
    if isinstance(wanted, (str, bytes)):  # "01" would be read as cameras "0" and "1"
        raise DisposeInputError(f"cameras must be a list of camera names, got the string {wanted!r}", file=path,
                                field="cameras", fix=f"pass a list, e.g. [{wanted!r}]")
    missing = [str(c) for c in wanted if str(c) not in available]
    if missing:
        raise DisposeInputError(f"camera(s) {missing} not in the file (it has {listed_names(available)})", file=path,
                                field="cameras", fix="choose cameras that exist in the calibration")
    return [str(c) for c in wanted]


def _camera_name(value: Any, path: Path, field: str) -> str:
    """A camera's name: a non-empty string without surrounding spaces or commas (the names pick detection
    files and ``--cameras A,B``), or an integer (written as its digits)."""
    if isinstance(value, int) and not isinstance(value, bool):
        return str(value)
    if not isinstance(value, str) or not value or value != value.strip() or "," in value or "/" in value:
        raise DisposeInputError(f"camera name {value!r} cannot name a camera (it names its detection file and "
                                "is chosen with --cameras A,B)", file=path, field=field,
                                fix="give every camera a name: non-empty, no surrounding spaces, no ',' or '/'")
    return value


def _numeric(key: str) -> bool:
    """ASCII digits only (``str.isdigit`` takes "²", which ``int`` refuses)."""
    return key.isascii() and key.isdigit()


def _camera_entries(path: Path, camera_ids: Sequence[str] | None, layout: str) -> tuple[dict, list[str]]:
    """The JSON object of camera entries keyed by name, and the selected names (numeric keys in numeric order)."""
    data = _load_json(path)
    if not isinstance(data, dict) or not data:
        raise DisposeInputError("expected an object of camera entries", file=path, field="<root>", fix=f"use {layout}")
    for key in data:
        _camera_name(key, path, repr(key))
    keys = sorted(data, key=lambda k: (not _numeric(k), int(k) if _numeric(k) else 0, k))
    return data, _select(keys, camera_ids, path)


def _check_intrinsics(K: np.ndarray, path: Path, field: str) -> None:
    """``K`` (3, 3) must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0."""
    problem = intrinsics_problem(torch.from_numpy(np.asarray(K, dtype=np.float64)))
    if problem is not None:
        raise DisposeInputError(problem, file=path, field=field,
                                fix="write K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]] in pixels (fx, fy > 0)")


def _check_unique(names: Sequence[str], path: Path, field: str) -> None:
    seen, dup = set(), []
    for n in names:
        (dup.append(n) if n in seen else seen.add(n))
    if dup:
        raise DisposeInputError(f"camera name(s) {sorted(set(dup))} appear more than once", file=path, field=field,
                                fix="give every camera its own name")


def _make(path: Path, K, R, t, dist, sizes, names, where=lambda name: f"cameras[{name}]",
          size_key: str = "image_size") -> Cameras:
    """Cameras from per-camera arrays, after the checks every format shares.

    ``where(name)`` is the field prefix of a camera in the file and ``size_key`` the name of its
    image-size field, for error messages.
    """
    if not names:
        raise DisposeInputError("no cameras", file=path, field="cameras", fix="list at least one camera")
    _check_unique(names, path, "cameras")
    for name, k, size in zip(names, K, sizes):
        _check_intrinsics(k, path, f"{where(name)}.K")
        if not (size > 0).all():
            raise DisposeInputError(f"image size must be positive, got {size.tolist()}", file=path,
                                    field=f"{where(name)}.{size_key}", fix="write (width, height) in pixels")
    Rs, ts = np.stack(R), np.stack(t)
    one_pose = np.abs(Rs - Rs[0]).max() <= SAME_POSE_TOLERANCE and np.abs(ts - ts[0]).max() <= SAME_POSE_TOLERANCE
    if len(names) > 1 and one_pose:
        raise DisposeInputError(f"every camera has the same pose (R and t{', all zero' if not ts.any() else ''}): the "
                                "file holds intrinsics only, or one camera's pose for all", file=path,
                                field=f"{where(names[0])}", fix="calibrate the cameras' extrinsics (their positions "
                                                                "and orientations in one world)")
    # Cameras.create repeats the checks on the stacked arrays and warns about non-mm translations and sizes
    # given as [height, width] (naming the file's size field)
    return Cameras.create(np.stack(K), np.stack(R), np.stack(t), np.stack(dist), np.stack(sizes), names=names,
                          source=str(path), size_field=size_key)


# ----------------------------------------------------------------------------- VoxelPose
def _size_of_camera(image_size, index: int, path: Path) -> np.ndarray:
    """Camera ``index``'s (W, H) from an ``image_size`` of one (W, H) for all cameras or one per camera."""
    try:
        arr = np.asarray(image_size, dtype=np.float64)
    except (TypeError, ValueError):
        arr = np.zeros(0)
    if arr.shape == (2,):
        return arr
    if arr.ndim == 2 and arr.shape[1] == 2 and index < arr.shape[0]:
        return arr[index]
    raise DisposeInputError(f"image_size must be one (W, H) or one (W, H) per camera, got {reprlib.repr(image_size)}",
                            file=path, field="image_size",
                            fix="pass e.g. image_size=(1032, 776), or a list with a (W, H) for every camera")


def _file_or_given_size(image_size, name: str, index: int, own: np.ndarray | None, path: Path, field: str,
                        label: str, hint: str = "") -> np.ndarray | None:
    """Camera ``name``'s (W, H): the file's own (``own``, from its field ``field``, called ``label`` in
    messages; a given size that differs is an error, its fix ending in ``hint``) or else the one of
    ``image_size`` (one (W, H), one per camera, or ``{name: (W, H)}``); None when neither gives it."""
    given = None
    if image_size is not None:
        if isinstance(image_size, dict):
            if name not in image_size and own is None:
                raise DisposeInputError(f"no image size for camera '{name}'", file=path, field="image_size",
                                        fix="give a (W, H) for every camera")
            size = image_size.get(name)
        else:
            size = _size_of_camera(image_size, index, path)
        given = None if size is None else _array(size, (2,), path, "image_size")
    if own is not None:
        if given is not None and not np.allclose(given, own):
            raise DisposeInputError(
                f"camera '{name}': the image size given ({given[0]:g}x{given[1]:g}) differs from the file's "
                f"{label} ({own[0]:g}x{own[1]:g})", file=path, field=field,
                fix=f"correct the file's {label}, or drop --image-size if you gave it{hint}")
        return own
    return given


def _warn_estimated_sizes(path: Path, names: Sequence[str]) -> None:
    """The warning for cameras whose image size is estimated as twice the principal point."""
    if names:
        listed = ", ".join(f"'{n}'" for n in names)
        warnings.warn(f"{path}: camera(s) {listed} have no image size; estimating each as twice its principal point "
                      "(pass image_size=(W, H); on the command line --image-size WxH)", ImageSizeEstimatedWarning,
                      stacklevel=3)


def read_voxelpose_calibration(path: str | Path, image_size=None, camera_ids: Sequence[str] | None = None
                               ) -> Cameras:
    """Read a VoxelPose-layout calibration (Shelf, Campus).

    The file maps camera keys ``"0"``, ``"1"``, ... to ``R`` (3x3 world to camera),
    ``T`` (3x1 camera centre in mm, so ``t = -R T``), ``fx fy cx cy`` (px), radial
    ``k`` (k1 k2 k3) and tangential ``p`` (p1 p2), optionally ``width``/``height``.

    Args:
        path: the JSON file.
        image_size: ``(W, H)`` for all cameras, a (V, 2) list, or ``{name: (W, H)}``; used
            when the file has no ``width``/``height`` (a size that differs from the file's is an
            error). Without either, the size is estimated from the principal point, with a warning.
        camera_ids: cameras to read, in this order (default: all, sorted numerically).

    Returns:
        Cameras in mm, named by their keys.
    """
    path = Path(path)
    data, names = _camera_entries(path, camera_ids, "the VoxelPose layout {'0': {R, T, fx, ...}, ...}")
    Ks, Rs, ts, dists, sizes, estimated = [], [], [], [], [], []
    for index, name in enumerate(names):
        entry = data[name]
        fx, fy, cx, cy = (float(_array(_get(entry, f, path, name), (1,), path, f"{name}.{f}")[0])
                          for f in ("fx", "fy", "cx", "cy"))
        K = _intrinsics(fx, fy, cx, cy)
        R = _rotation(_get(entry, "R", path, name), path, f"{name}.R")
        T = _array(_get(entry, "T", path, name), (3,), path, f"{name}.T")
        _warn_unread_distortion(entry, ("k", "p"), path, name)
        k = _array(entry.get("k", [0.0, 0.0, 0.0]), (3,), path, f"{name}.k")
        p = _array(entry.get("p", [0.0, 0.0]), (2,), path, f"{name}.p")
        Ks.append(K)
        Rs.append(R)
        ts.append(-R @ T)
        dists.append(np.array([k[0], k[1], p[0], p[1], k[2], 0.0, 0.0, 0.0]))
        own = (_array([entry["width"], entry["height"]], (2,), path, f"{name}.width/height")
               if "width" in entry and "height" in entry else None)
        size = _file_or_given_size(image_size, name, index, own, path, f"{name}.width/height", "width/height",
                                   " (dispose eval gives the dataset's own image size: use that dataset's calibration)")
        if size is None:
            estimated.append(name)
            size = np.round(2 * K[:2, 2])
        sizes.append(size)
    _warn_estimated_sizes(path, estimated)
    return _make(path, Ks, Rs, ts, dists, sizes, names, where=str, size_key="width/height")


# ----------------------------------------------------------------------------- CMU Panoptic
def read_panoptic_calibration(path: str | Path, cameras: Sequence[str] | None = None,
                              setup: str | None = None, z_up: bool = True) -> Cameras:
    """Read a CMU Panoptic ``calibration_<seq>.json`` (cm, y down) into mm, z up.

    Args:
        path: the JSON file (``{"cameras": [{name, type, resolution, K, distCoef, R, t}]}``).
        cameras: camera names such as ``("00_03", "00_06")``; exclusive with ``setup``.
        setup: a name in :data:`PANOPTIC_SETUPS` (``"CMU0"``, ``"CMU0(3)"``, ... ``"CMU4"``).
            With neither, all HD cameras are read.
        z_up: apply the release's remap ``(x, y, z) -> (x, z, -y)``: a world point
            ``X_new = M X_old``, so ``R_new = R M^T``. False keeps the Panoptic axes.

    Returns:
        Cameras in mm with ``t = 10 t_cm``, ``distCoef [k1 k2 p1 p2 k3]`` as the first five
        OpenCV coefficients and ``resolution`` as image size.
    """
    path = Path(path)
    if cameras is not None and setup is not None:
        raise DisposeInputError("give either cameras or setup, not both", field="setup",
                                fix="drop one of the two arguments")
    if setup is not None:
        check_choice(setup, PANOPTIC_SETUPS, "setup", "Panoptic camera setup")
        cameras = PANOPTIC_SETUPS[setup]
    data = _load_json(path)
    entries = data.get("cameras") if isinstance(data, dict) else None
    if not isinstance(entries, list):
        raise DisposeInputError("missing camera list", file=path, field="cameras",
                                fix="use the Panoptic layout {'cameras': [...]}")
    named = [(_camera_name(e.get("name"), path, f"cameras[{i}].name"), e) for i, e in enumerate(entries)
             if isinstance(e, dict)]
    _check_unique([n for n, _ in named], path, "cameras")
    by_name = dict(named)
    if cameras is None:
        cameras = [n for n, e in by_name.items() if e.get("type", "hd") == "hd"]
    names = _select(list(by_name), cameras, path)
    M = PANOPTIC_TO_ZUP if z_up else np.eye(3)
    Ks, Rs, ts, dists, sizes = [], [], [], [], []
    for name in names:
        entry = by_name[name]
        where = f"cameras[{name}]"
        Ks.append(_array(_get(entry, "K", path, where), (3, 3), path, f"{where}.K"))
        Rs.append(_rotation(_get(entry, "R", path, where), path, f"{where}.R") @ M.T)
        ts.append(_array(_get(entry, "t", path, where), (3,), path, f"{where}.t") * CM_TO_MM)
        _warn_unread_distortion(entry, ("distCoef",), path, name)
        d5 = _array(entry.get("distCoef", [0.0] * 5), (5,), path, f"{where}.distCoef")
        dists.append(np.concatenate([d5, np.zeros(3)]))
        if "resolution" in entry:
            sizes.append(_array(entry["resolution"], (2,), path, f"{where}.resolution"))
        else:
            warnings.warn(f"{path}: camera '{name}' has no resolution; estimating from the principal point",
                          ImageSizeEstimatedWarning, stacklevel=2)
            sizes.append(np.round(2 * Ks[-1][:2, 2]))
    return _make(path, Ks, Rs, ts, dists, sizes, names, size_key="resolution")


# ----------------------------------------------------------------------------- 4D Association
def read_4da_calibration(path: str | Path, camera_ids: Sequence[str] | None = None) -> Cameras:
    """Read a 4D Association calibration: per camera ``K`` (9, row-major), ``RT`` (12, row-major
    3x4 world to camera, metres), ``imgSize`` ``(W, H)``; optional ``distCoeff`` (OpenCV order)."""
    path = Path(path)
    data, names = _camera_entries(path, camera_ids, "the 4D Association layout {'0': {K, RT, imgSize}, ...}")
    Ks, Rs, ts, dists, sizes = [], [], [], [], []
    for name in names:
        entry = data[name]
        Ks.append(_array(_get(entry, "K", path, name), (3, 3), path, f"{name}.K"))
        RT = _array(_get(entry, "RT", path, name), (3, 4), path, f"{name}.RT")
        Rs.append(_rotation(RT[:, :3], path, f"{name}.RT[:, :3]"))
        ts.append(RT[:, 3] * M_TO_MM)
        _warn_unread_distortion(entry, ("distCoeff",), path, name)
        dists.append(_dist_vector(entry["distCoeff"], path, f"{name}.distCoeff") if "distCoeff" in entry
                     else np.zeros(8))
        sizes.append(_array(_get(entry, "imgSize", path, name), (2,), path, f"{name}.imgSize"))
    return _make(path, Ks, Rs, ts, dists, sizes, names, where=str, size_key="imgSize")


# ----------------------------------------------------------------------------- units and rotation vectors
def _unit_factor(units: str | None, path: Path) -> float:
    """The mm factor of a ``units`` option ("mm", "cm" or "m")."""
    if units not in CALIBRATION_UNITS:
        raise DisposeInputError(f"unknown length unit {units!r}", file=path, field="units",
                                fix=f"choose one of {', '.join(CALIBRATION_UNITS)}")
    return CALIBRATION_UNITS[units]


def _rotation_of(value: Any, path: Path, field: str) -> np.ndarray:
    """A world-to-camera rotation given as a Rodrigues vector (3 numbers, angle in radians along the axis;
    ``cv2.Rodrigues``) or as a 3 x 3 matrix."""
    arr = np.asarray(value, dtype=object)
    if arr.size == 3:
        return Rotation.from_rotvec(_array(value, (3,), path, field)).as_matrix()
    if arr.size == 9:
        return _rotation(value, path, field)
    raise DisposeInputError(f"expected a rotation vector (3 numbers) or a 3 x 3 matrix, got {arr.size} numbers",
                            file=path, field=field, fix="write the Rodrigues vector of the world-to-camera rotation")


# ----------------------------------------------------------------------------- EasyMocap (OpenCV YAML)
def _storage_file(folder: Path, stem: str) -> Path | None:
    found = [folder / f"{stem}{suffix}" for suffix in YAML_SUFFIXES if (folder / f"{stem}{suffix}").is_file()]
    return found[0] if found else None


def easymocap_files(path: str | Path) -> tuple[Path, Path]:
    """``intri.yml`` and ``extri.yml`` (or ``.yaml``) of an EasyMocap calibration named by either of them (or by
    their folder)."""
    path = Path(path)
    if not path.exists():
        raise DisposeInputError("calibration file not found", file=path, fix="pass an existing intri.yml or extri.yml")
    folder = path if path.is_dir() else path.parent
    if path.is_file() and path.stem not in EASYMOCAP_STEMS:
        raise DisposeInputError("an EasyMocap calibration is the pair intri.yml + extri.yml, and this file has another "
                                "name", file=path,
                                fix="rename the pair intri.yml and extri.yml (an OpenCV YAML of another tool: convert "
                                    "it to the native format, docs/formats.md)")
    intri, extri = (_storage_file(folder, stem) for stem in EASYMOCAP_STEMS)
    if path.is_dir() and intri is None and extri is None:
        raise DisposeInputError("is a folder without intri.yml / extri.yml", file=path,
                                fix="pass the calibration file itself")
    for stem, f in zip(EASYMOCAP_STEMS, (intri, extri)):
        if f is None:
            other = path.name if path.is_file() else "the other"
            raise DisposeInputError(f"an EasyMocap calibration needs both {' and '.join(EASYMOCAP_FILES)}; "
                                    f"{stem}.yml is missing", file=folder, fix=f"put {stem}.yml beside {other}")
    return intri, extri


def _storage_matrix(doc: dict, key: str, shape: tuple[int, ...], path: Path) -> np.ndarray:
    value = doc.get(key)
    if value is None:
        raise DisposeInputError("missing", file=path, field=key, fix=f"add {key} (an opencv-matrix) for the camera")
    if not isinstance(value, np.ndarray):
        raise DisposeInputError(f"expected an opencv-matrix, got {value!r:.60}", file=path, field=key,
                                fix="write it as !!opencv-matrix with rows, cols, dt, data")
    return _array(value, shape, path, key)


def _warn_unread_storage_distortion(intri: dict, name: str, path: Path) -> None:
    """Warn when camera ``name`` has neither ``dist_`` nor ``D_`` but another key of it that looks like a
    distortion (it would be taken without one)."""
    odd = [k for k in intri if k.endswith(f"_{name}") and k[: -len(name) - 1] not in EASYMOCAP_INTRI_PREFIXES
           and "dist" in k.lower()]
    if odd:
        warnings.warn(f"{path}: camera '{name}' has no dist_{name} / D_{name} but a key {odd[0]!r}, which dispose "
                      f"does not read: the camera is taken WITHOUT lens distortion (rename it dist_{name} if it holds "
                      "the coefficients)", stacklevel=4)


def _storage_names(doc: dict, path: Path) -> list[str]:
    names = doc.get("names")
    if not isinstance(names, list):
        what = ("no EasyMocap file (no camera list 'names' and no K_<camera>)"
                if not any(k.startswith(("K_", "R_", "T_")) for k in doc) else "missing camera list")
        raise DisposeInputError(what, file=path, field="names",
                                fix="list the cameras: names: [\"01\", \"02\", ...] (EasyMocap writes it)")
    names = [_camera_name(n, path, f"names[{i}]") for i, n in enumerate(names)]
    _check_unique(names, path, "names")
    return names


def easymocap_names(path: str | Path) -> list[str]:
    """The camera names of an EasyMocap calibration (``intri.yml``'s ``names``, in order)."""
    intri_path, _ = easymocap_files(path)
    return _storage_names(read_opencv_yaml(intri_path), intri_path)


def read_easymocap_calibration(path: str | Path, camera_ids: Sequence[str] | None = None, image_size=None,
                               units: str = EASYMOCAP_UNITS) -> Cameras:
    """Read an EasyMocap calibration: ``intri.yml`` and ``extri.yml`` (OpenCV FileStorage YAML) in one folder.

    ``intri.yml``: ``names`` (the camera list), per camera ``K_<name>`` (3 x 3, px), optionally
    ``dist_<name>`` (OpenCV order, 4/5/8 numbers) and ``H_<name>`` / ``W_<name>`` (image size, px).
    ``extri.yml``: ``Rot_<name>`` (3 x 3 world to camera) or ``R_<name>`` (its Rodrigues vector; when both
    are given they must agree) and ``T_<name>`` (3 x 1, in ``units``: metres in EasyMocap).

    Args:
        path: either file (or their folder); the other one must lie beside it.
        camera_ids: cameras to read, in this order (default: the ``names`` order); every camera read needs its
            extrinsics (:func:`easymocap_names` lists the file's cameras, e.g. to pick those).
        image_size: ``(W, H)`` for all cameras, a (V, 2) list (one per camera of ``names``), or
            ``{name: (W, H)}``, for cameras without
            ``H_``/``W_``; without either, estimated from the principal point, with a warning.
        units: the length unit of ``T`` ("mm", "cm", "m").
    """
    intri_path, extri_path = easymocap_files(path)
    scale = _unit_factor(units, intri_path)
    intri, extri = read_opencv_yaml(intri_path), read_opencv_yaml(extri_path)
    all_names = _storage_names(intri, intri_path)
    names = _select(all_names, camera_ids, intri_path)
    per_camera = np.asarray(image_size, dtype=object) if image_size is not None and not isinstance(image_size, dict) \
        else None
    if per_camera is not None and per_camera.ndim == 2 and len(per_camera) != len(all_names):
        raise DisposeInputError(f"image_size lists {len(per_camera)} sizes for the {len(all_names)} cameras of "
                                "intri.yml", file=intri_path, field="image_size",
                                fix="give one (W, H) per camera of intri.yml's names, in that order, or a "
                                    "{name: (W, H)} mapping")
    def posed(n: str) -> bool:
        return f"T_{n}" in extri and (f"R_{n}" in extri or f"Rot_{n}" in extri)
    unposed = [n for n in names if not posed(n)]
    if unposed:  # e.g. intri.yml of every camera, extri.yml of those calibrated together (a real folder: 32 and 11)
        others = [n for n in all_names if posed(n)]
        raise DisposeInputError(f"camera(s) {listed_names(unposed)} have no extrinsics (T_ and R_ or Rot_)",
                                file=extri_path, field=f"T_{unposed[0]}",
                                fix=(f"use the cameras that have them (the command line's --cameras "
                                     f"{','.join(others)}; camera_ids in the API)" if len(others) >= 2
                                     else "calibrate the extrinsics of these cameras (EasyMocap calib/extri)"))
    Ks, Rs, ts, dists, sizes, estimated = [], [], [], [], [], []
    for name in names:
        Ks.append(_storage_matrix(intri, f"K_{name}", (3, 3), intri_path))
        dist_key = next((k for k in (f"dist_{name}", f"D_{name}") if k in intri), None)
        if dist_key is None:
            _warn_unread_storage_distortion(intri, name, intri_path)
        dists.append(np.zeros(8) if dist_key is None else _dist_vector(np.asarray(intri[dist_key]).tolist(),
                                                                       intri_path, dist_key))
        if f"Rot_{name}" in extri:
            R = _rotation(_storage_matrix(extri, f"Rot_{name}", (3, 3), extri_path), extri_path, f"Rot_{name}")
            if f"R_{name}" in extri:
                R_vec = _rotation_of(_storage_matrix(extri, f"R_{name}", (3,), extri_path), extri_path, f"R_{name}")
                if np.abs(R_vec - R).max() > ROTATION_TOLERANCE:
                    raise DisposeInputError(f"camera '{name}': the rotation vector R_{name} and the matrix "
                                            f"Rot_{name} differ", file=extri_path, field=f"R_{name}",
                                            fix=f"write both from the same calibration; EasyMocap itself reads "
                                                f"R_{name} only: if that one is right, delete Rot_{name}")
        else:
            R = _rotation_of(_storage_matrix(extri, f"R_{name}", (3,), extri_path), extri_path, f"R_{name}")
        Rs.append(R)
        ts.append(_storage_matrix(extri, f"T_{name}", (3,), extri_path) * scale)
        H, W = intri.get(f"H_{name}"), intri.get(f"W_{name}")
        own = (None if H is None or W is None else
               np.array([number(W, intri_path, f"W_{name}"), number(H, intri_path, f"H_{name}")]))
        size = _file_or_given_size(image_size, name, all_names.index(name), own, intri_path, f"W_{name}/H_{name}",
                                   "W_/H_")
        if size is None:
            estimated.append(name)
            size = np.round(2 * Ks[-1][:2, 2])
        sizes.append(size)
    _warn_estimated_sizes(intri_path, estimated)
    return _make(intri_path, Ks, Rs, ts, dists, sizes, names, where=lambda n: n, size_key="W_/H_")


# ----------------------------------------------------------------------------- Anipose / Pose2Sim TOML
def _read_toml(path: Path) -> dict:
    if not path.is_file():
        raise DisposeInputError("calibration file not found" if not path.exists() else "is a folder, not a file",
                                file=path, fix="pass an existing calibration.toml")
    try:
        return tomllib.loads(read_utf8_text(path))
    except tomllib.TOMLDecodeError as e:
        raise DisposeInputError(f"not valid TOML ({e})", file=path,
                                fix="pass the calibration.toml that Anipose or Pose2Sim wrote") from None


def _guessed_units(Rs, ts, path: Path) -> str:
    span = camera_span_mm(torch.from_numpy(np.stack(Rs)), torch.from_numpy(np.stack(ts)))
    units = "m" if span < TOML_METRE_SPAN_LIMIT else "mm"
    warnings.warn(f"{path}: the file does not state its length unit; its camera centres lie up to {span:.4g} "
                  f"units apart, so it is read in {'metres' if units == 'm' else 'millimetres'} (a rig spanning "
                  f"under {TOML_METRE_SPAN_LIMIT:g} units is taken as metres); if that is wrong, convert it once: "
                  "dispose calibration FILE --units mm|cm|m --out cameras.json", CalibrationUnitsGuessedWarning,
                  stacklevel=3)
    return units


def read_toml_calibration(path: str | Path, camera_ids: Sequence[str] | None = None,
                          units: str | None = None) -> Cameras:
    """Read an Anipose / aniposelib / Pose2Sim ``calibration.toml``.

    Every table holding a ``matrix`` is a camera (``[cam_0]``, ...; ``[metadata]`` is skipped): ``name``
    (default: the table's name), ``size`` ``[W, H]`` px, ``matrix`` 3 x 3 px, ``distortions`` (OpenCV
    order, 4/5/8 numbers), ``rotation`` (Rodrigues vector of the world-to-camera rotation, or a 3 x 3
    matrix), ``translation`` (3, the calibration board's unit). Fisheye cameras (``fisheye = true``) are
    refused: dispose models OpenCV's pinhole distortion only.

    Args:
        camera_ids: cameras to read (names), in this order (default: the file's order).
        units: the length unit of ``translation`` ("mm", "cm", "m"); None = guessed from the rig's size
            (:data:`TOML_METRE_SPAN_LIMIT`), with a :class:`CalibrationUnitsGuessedWarning`.
    """
    path = Path(path)
    scale = None if units is None else _unit_factor(units, path)
    data = _read_toml(path)
    tables = [(key, entry) for key, entry in data.items() if isinstance(entry, dict) and "matrix" in entry]
    if not tables:
        raise DisposeInputError("no camera tables (tables with a 'matrix')", file=path, field="<root>",
                                fix="use the Anipose layout: [cam_0] name, size, matrix, distortions, rotation, "
                                    "translation")
    named = [(_camera_name(entry.get("name", key), path, f"{key}.name"), key, entry) for key, entry in tables]
    _check_unique([n for n, _, _ in named], path, "name")
    by_name = {n: (key, entry) for n, key, entry in named}
    names = _select(list(by_name), camera_ids, path)
    Ks, Rs, ts, dists, sizes = [], [], [], [], []
    for name in names:
        key, entry = by_name[name]
        if entry.get("fisheye") is True:
            raise DisposeInputError(f"camera '{name}' is a fisheye camera, which dispose does not model", file=path,
                                    field=f"{key}.fisheye",
                                    fix="calibrate it with the pinhole model, or undistort its detections with "
                                        "cv2.fisheye.undistortPoints(points, K, D, P=K) and then set fisheye = false "
                                        "and distortions = [0, 0, 0, 0] for it")
        Ks.append(_array(entry["matrix"], (3, 3), path, f"{key}.matrix"))
        Rs.append(_rotation_of(_get(entry, "rotation", path, key), path, f"{key}.rotation"))
        ts.append(_array(_get(entry, "translation", path, key), (3,), path, f"{key}.translation"))
        _warn_unread_distortion(entry, ("distortions",), path, name)
        dists.append(_dist_vector(entry["distortions"], path, f"{key}.distortions") if "distortions" in entry
                     else np.zeros(8))
        sizes.append(_array(_get(entry, "size", path, key), (2,), path, f"{key}.size"))
    if scale is None:
        scale = CALIBRATION_UNITS[_guessed_units(Rs, ts, path)]
    table_of = {n: key for n, (key, _) in by_name.items()}
    return _make(path, Ks, Rs, [t * scale for t in ts], dists, sizes, names, where=lambda n: table_of[n],
                 size_key="size")


# ----------------------------------------------------------------------------- native
def write_native_calibration(cams: Cameras, path: str | Path, notes: dict | None = None) -> None:
    """Write ``cams`` in the native JSON format (mm, world to camera, OpenCV 8-vector); ``notes``: informative
    top-level keys written as well (e.g. ``{"levelled": ...}`` by ``dispose calibration --level``; not read back)."""
    taken = sorted(set(notes or {}) & {"format", "version", "units", "convention", "cameras"})
    if taken:
        raise DisposeInputError(f"notes {taken} would replace the format's own keys", field="notes",
                                fix="name the notes otherwise")
    doc = {
        "format": NATIVE_FORMAT,
        "version": NATIVE_VERSION,
        "units": "mm",
        "convention": "x_cam = R X_world + t; OpenCV axes; dist = k1 k2 p1 p2 k3 k4 k5 k6; image_size = W H",
        "cameras": [
            {"name": name, "K": cams.K[v].tolist(), "R": cams.R[v].tolist(), "t": cams.t[v].tolist(),
             "dist": cams.dist[v].tolist(), "image_size": [int(round(x)) for x in cams.image_size[v].tolist()]}
            for v, name in enumerate(cams.names)
        ],
        **(notes or {}),
    }
    atomic_write_text(path, json.dumps(doc, indent=1))


def read_native_calibration(path: str | Path, camera_ids: Sequence[str] | None = None) -> Cameras:
    """Read the native format written by :func:`write_native_calibration` (see ``docs/formats.md``)."""
    path = Path(path)
    data = _load_json(path)
    if not isinstance(data, dict) or data.get("format") != NATIVE_FORMAT:
        raise DisposeInputError(f"not a '{NATIVE_FORMAT}' file", file=path, field="format",
                                fix=f"set \"format\": \"{NATIVE_FORMAT}\"")
    if data.get("version") != NATIVE_VERSION:
        raise DisposeInputError(f"unsupported version {data.get('version')!r}", file=path, field="version",
                                fix=f"write version {NATIVE_VERSION}")
    if data.get("units", "mm") != "mm":
        raise DisposeInputError(f"units must be 'mm', got {data.get('units')!r}", file=path, field="units",
                                fix="convert t to millimetres")
    entries = data.get("cameras")
    if not isinstance(entries, list):
        raise DisposeInputError("missing camera list", file=path, field="cameras", fix="add a 'cameras' list")
    listed = [_camera_name(_get(e, "name", path, f"cameras[{i}]"), path, f"cameras[{i}].name")
              for i, e in enumerate(entries)]
    _check_unique(listed, path, "cameras")
    by_name = dict(zip(listed, entries))
    names = _select(list(by_name), camera_ids, path)
    Ks, Rs, ts, dists, sizes = [], [], [], [], []
    for name in names:
        e, where = by_name[name], f"cameras[{name}]"
        Ks.append(_array(_get(e, "K", path, where), (3, 3), path, f"{where}.K"))
        Rs.append(_rotation(_get(e, "R", path, where), path, f"{where}.R"))
        ts.append(_array(_get(e, "t", path, where), (3,), path, f"{where}.t"))
        _warn_unread_distortion(e, ("dist",), path, name)
        dists.append(_dist_vector(e["dist"], path, f"{where}.dist") if "dist" in e else np.zeros(8))
        sizes.append(_array(_get(e, "image_size", path, where), (2,), path, f"{where}.image_size"))
    return _make(path, Ks, Rs, ts, dists, sizes, names)


# ----------------------------------------------------------------------------- auto-detect
def detect_calibration_format(data: Any) -> str | None:
    """``"native"``, ``"panoptic"``, ``"4da"``, ``"voxelpose"`` or None for a parsed JSON document."""
    if not isinstance(data, dict):
        return None
    if data.get("format") == NATIVE_FORMAT:
        return "native"
    if isinstance(data.get("cameras"), list):
        entries = [e for e in data["cameras"] if isinstance(e, dict)]
        native_keys = any(k in e for e in entries for k in NATIVE_ONLY_KEYS)
        panoptic_keys = any(k in e for e in entries for k in PANOPTIC_ONLY_KEYS)
        # a native file that lost its "format" field: the native reader says what is missing
        return "native" if native_keys and not panoptic_keys else "panoptic"
    entries = [v for v in data.values() if isinstance(v, dict)]
    if entries and len(entries) == len(data):
        if all("RT" in e and "K" in e for e in entries):
            return "4da"
        if all("T" in e and "R" in e for e in entries):  # the VoxelPose reader names a missing fx, fy, ...
            return "voxelpose"
    return None


# formats told by the file name: OpenCV YAML (EasyMocap) and TOML (Anipose, Pose2Sim); every other file is JSON
SUFFIX_FORMATS = {".yml": "easymocap", ".yaml": "easymocap", ".toml": "toml"}


def calibration_format(path: str | Path) -> str | None:
    """The format of a calibration file: by its suffix (:data:`SUFFIX_FORMATS`), else from its JSON content
    (:func:`detect_calibration_format`); errors if it cannot be read. A folder holding EasyMocap's
    ``intri.yml`` / ``extri.yml`` is ``"easymocap"``."""
    path = Path(path)
    if path.suffix.lower() in SUFFIX_FORMATS:
        return SUFFIX_FORMATS[path.suffix.lower()]
    if path.is_dir() and any(_storage_file(path, stem) for stem in EASYMOCAP_STEMS):
        return "easymocap"
    return detect_calibration_format(_load_json(path))


def calibration_files(path: str | Path) -> list[Path]:
    """Every file that the calibration ``path`` is read from: EasyMocap's two, else ``path`` itself (what
    runs fingerprint to notice a changed calibration)."""
    return list(easymocap_files(path)) if calibration_format(path) == "easymocap" else [Path(path)]


def calibration_stats(path: str | Path, name: str) -> list[list]:
    """:func:`~dispose.fileio.file_stats` of the calibration's files (:func:`calibration_files`): the first named
    ``name``, a second one (EasyMocap's extri.yml) ``name`` + ``"+"`` + its file name."""
    files = calibration_files(path)
    return file_stats(files, [name] + [f"{name}+{f.name}" for f in files[1:]])


def load_calibration_with_sizes(path: str | Path, **kwargs) -> tuple[Cameras, bool]:
    """:func:`load_calibration`, and whether every image size came from the file or ``kwargs``
    (False when any was estimated from the principal point; that warning is still shown)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        cams = load_calibration(path, **kwargs)
    for w in caught:  # shown again, as load_calibration alone would
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return cams, not any(issubclass(w.category, ImageSizeEstimatedWarning) for w in caught)


_READERS = {"native": read_native_calibration, "panoptic": read_panoptic_calibration,
            "4da": read_4da_calibration, "voxelpose": read_voxelpose_calibration,
            "easymocap": read_easymocap_calibration, "toml": read_toml_calibration}
CALIBRATION_FORMATS = tuple(_READERS)  # what detect_calibration_format returns


def reader_options(fmt: str) -> frozenset[str]:
    """The keyword options the reader of format ``fmt`` takes (what :func:`load_calibration` passes on)."""
    return frozenset(inspect.signature(_READERS[fmt]).parameters) - {"path"}


# the command-line flag of each reader option, named by check_reader_options
OPTION_FLAGS = {"image_size": "--image-size", "setup": "--setup", "units": "--units"}


def reader_selection(path: str | Path, cameras: Sequence[str]) -> tuple[dict, list[str] | None]:
    """The reader option that reads only the ``cameras`` wanted (``--cameras``), for the formats whose files may
    hold cameras that cannot be read (EasyMocap: an ``intri.yml`` of more cameras than ``extri.yml`` calibrated):
    ``{"camera_ids": [...]}`` after the checks of :func:`checked_camera_list` against the file's camera list,
    and that list (each camera's index in it names index-named detection files); else ``({}, None)`` (the other
    formats read every camera; :func:`select_cameras` picks and checks after)."""
    if cameras and Path(path).exists() and calibration_format(path) == "easymocap":
        names = easymocap_names(path)
        return {"camera_ids": checked_camera_list(cameras, names, path)}, names
    return {}, None


def load_selected_cameras(path: str | Path, cameras: Sequence[str] = (), at_least_two: bool = False, **options
                          ) -> tuple[Cameras, list[int] | None, bool]:
    """The cameras of a calibration file that ``cameras`` (``--cameras``; () = all) picks, read with the
    reader ``options`` (checked against the file's format, :func:`check_reader_options`); each camera's index
    in the file's camera list (None = all, in order; :func:`select_cameras`), and whether every image size came
    from the file or ``options`` (:func:`load_calibration_with_sizes`). ``at_least_two``: a calibration of one
    camera is an error (before ``cameras``, whose own check would offer a choice among that one camera)."""
    check_reader_options(path, options)
    selection, file_names = reader_selection(path, cameras)
    cams, sizes_known = load_calibration_with_sizes(path, **options, **selection)
    if at_least_two and cams.num_views < 2:  # (an EasyMocap subset read with camera_ids passed those checks)
        raise DisposeInputError("the calibration has one camera; triangulating people needs at least 2",
                                file=path, field="cameras", fix="give a calibration of two or more cameras")
    cams, view_ids = select_cameras(cams, cameras, path)
    if file_names is not None:  # read as a subset: each camera's index in the file's full list
        view_ids = [file_names.index(n) for n in cams.names]
    return cams, view_ids, sizes_known


def check_reader_options(path: str | Path, options: dict) -> None:
    """Refuse reader ``options`` (e.g. ``image_size``, ``setup``) that the format of the calibration
    ``path`` does not take, naming the option's flag (:data:`OPTION_FLAGS`) and the formats that do."""
    path = Path(path)
    fmt = calibration_format(path) if options and path.exists() else None
    for key in options if fmt is not None else ():
        if key not in reader_options(fmt):
            flag = OPTION_FLAGS.get(key, key)
            takers = [f for f in CALIBRATION_FORMATS if key in reader_options(f)]
            raise DisposeInputError(f"{flag} does not apply to a {fmt} calibration (only to {', '.join(takers)})",
                                    file=path, field=flag, fix=f"drop {flag}")


def load_calibration(path: str | Path, **kwargs) -> Cameras:
    """Read any supported calibration file, detecting its format (:func:`calibration_format`).

    Keyword arguments go to the format's reader (e.g. ``image_size`` for VoxelPose,
    ``setup``/``cameras`` for Panoptic; :func:`reader_options`).
    """
    path = Path(path)
    fmt = calibration_format(path)
    if fmt is None:
        raise DisposeInputError("unknown calibration format", file=path, field="<root>",
                                fix="use one of: " + "; ".join(SUPPORTED_FORMATS))
    reader = _READERS[fmt]
    allowed = reader_options(fmt)
    unknown = sorted(set(kwargs) - allowed)
    if unknown:
        raise DisposeInputError(f"option(s) {unknown} do not apply to the {fmt} format", file=path,
                                field="kwargs", fix=f"use only {sorted(allowed)}")
    return reader(path, **kwargs)


def checked_camera_list(wanted: Sequence[str], available: Sequence[str], source: str | Path,
                        field: str = "--cameras") -> list[str]:
    """``wanted`` camera names (stripped) after the checks of a ``--cameras`` list against the calibration's
    ``available`` names: none empty, all known, none twice, at least two."""
    blank = [i for i, c in enumerate(wanted) if not c.strip()]
    if blank:
        raise DisposeInputError(f"camera name {blank[0] + 1} of {len(wanted)} is empty", field=field,
                                fix="list camera names separated by single commas, e.g. 00_03,00_06")
    wanted = [c.strip() for c in wanted]
    unknown = [c for c in wanted if c not in available]
    if unknown:
        raise DisposeInputError(f"cameras {unknown} are not in the calibration", file=source, field=field,
                                fix=f"choose among {listed_names(available)}")
    twice = sorted({c for c in wanted if wanted.count(c) > 1})
    if twice:
        raise DisposeInputError(f"cameras {twice} are listed more than once", field=field,
                                fix="list each camera once, separated by commas")
    if len(wanted) < 2:
        raise DisposeInputError(f"{field} {','.join(wanted)} leaves one camera; triangulating people needs at least 2",
                                field=field, fix=f"choose two or more of {list(available)}")
    return wanted


def select_cameras(cams: Cameras, wanted: Sequence[str], source: str | Path, field: str = "--cameras"
                   ) -> tuple[Cameras, list[int] | None]:
    """The cameras ``wanted`` (names, in that order) of a calibration read from ``source``, and each
    one's index in it; ``wanted`` empty = all cameras, with ``None`` for the indices."""
    if not wanted:
        return cams, None
    wanted = checked_camera_list(wanted, cams.names, source, field)
    ids = [cams.names.index(c) for c in wanted]
    return cams.subset(ids), ids
