"""A rig of calibrated pinhole cameras with OpenCV distortion.

:class:`Cameras` is a frozen dataclass holding V cameras as stacked tensors; all
derived quantities (centres, projection matrices) are computed on demand, never
stored. See :mod:`dispose.geometry` for the conventions.

>>> import torch
>>> cams = Cameras.from_lookat(eye=torch.tensor([[0., -3000., 1500.]]),
...                            target=torch.tensor([[0., 0., 1000.]]), focal=1000.,
...                            image_size=(1000, 800))
>>> uv, depth = cams.project(torch.tensor([[0., 0., 1000.]]))
>>> [round(float(c), 3) for c in uv[0, 0]]
[500.0, 400.0]
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np
import torch

from dispose.checks import check_shape
from dispose.errors import DisposeInputError, listed_names, user_stacklevel
from dispose.geometry.distortion import distort_normalized, undistort_normalized

# A point counts as in front of a camera when its depth exceeds this (mm); as the release.
MIN_DEPTH_MM = 1e-3


def world_to_camera(points_world: torch.Tensor, R_w2c: torch.Tensor, t_w2c: torch.Tensor) -> torch.Tensor:
    """Map world points into camera frames.

    Args:
        points_world: (V, P, 3) mm, or (P, 3) shared by all views.
        R_w2c: (V, 3, 3).
        t_w2c: (V, 3) mm.

    Returns:
        (V, P, 3) camera-frame points in mm.
    """
    if points_world.dim() == 2:
        points_world = points_world.unsqueeze(0).expand(R_w2c.shape[0], -1, -1)
    return torch.einsum("vij,vpj->vpi", R_w2c, points_world) + t_w2c[:, None, :]


def project_points(points_world: torch.Tensor, K: torch.Tensor, R_w2c: torch.Tensor, t_w2c: torch.Tensor,
                   dist: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Project world points into V cameras with distortion.

    Args:
        points_world: (V, P, 3) or (P, 3) mm.
        K: (V, 3, 3) intrinsics in pixels.
        R_w2c, t_w2c: (V, 3, 3), (V, 3) world to camera.
        dist: (V, 8) OpenCV coefficients.

    Returns:
        uv: (V, P, 2) pixels (meaningless where depth <= 0).
        depth: (V, P) camera-frame z in mm.
    """
    x_cam = world_to_camera(points_world, R_w2c, t_w2c)
    depth = x_cam[..., 2]
    z = torch.where(depth.abs() < MIN_DEPTH_MM, torch.full_like(depth, MIN_DEPTH_MM), depth)
    xy = x_cam[..., :2] / z.unsqueeze(-1)
    xy_d = distort_normalized(xy, dist[:, None, :])
    uv = torch.einsum("vij,vpj->vpi", K[:, :2, :2], xy_d) + K[:, None, :2, 2]
    return uv, depth


# |R R^T - I| and |det R - 1| above this reject a rotation; Shelf's R is stored with 6 decimals,
# so its orthogonality error is ~1e-6.
ROTATION_TOLERANCE = 1e-3
# K must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0; entries meant to be 0 or 1 may
# deviate by this much (files store them as printed floats).
INTRINSICS_TOLERANCE = 1e-6
# ours: camera centres of a real multi-view rig lie further apart than this; closer ones mean the
# translations are not in millimetres (e.g. metres), and a warning says so.
MIN_CAMERA_SPREAD_MM = 20.0

# ours: the world is taken to be z up (docs/conventions.md). Upright cameras show it: the mean over cameras
# of each image's up direction (-(row 1 of R)) in world coordinates is long (they agree) and points along +z;
# when it is this long but within UP_MAX_Z_SHARE of its length from +z (y up, z down), a warning says so.
UP_MIN_AGREEMENT = 0.7
UP_MAX_Z_SHARE = 0.2
# ours: a camera whose optical axis is within ~25 degrees of -z looks down from above (a ceiling camera): its
# image's up direction is horizontal and says nothing about the world's, so it is left out of that vote
DOWN_LOOKING_COS = 0.9


# ours (size_looks_swapped): a principal point off the image centre by more than SWAPPED_SIZE_OFF of the size
# on some axis, and within SWAPPED_SIZE_NEAR of it on both axes with width and height exchanged, means an
# image size given as [height, width] (real cameras: within ~0.05; Shelf, Campus, Panoptic: < 0.03)
SWAPPED_SIZE_OFF = 0.25
SWAPPED_SIZE_NEAR = 0.1
# ours: a principal point farther than this share of the image size from the centre (in the outer 10 % or
# outside the image) means K does not belong to that image size (a larger image's, normalised units)
PRINCIPAL_POINT_MAX_OFF = 0.4
# ours: centres -R^T t this close together (mm) are one point: cameras around a target whose camera-to-world
# (R, t) were given (a rig in metres spreads its centres over ~1-10 "mm")
SAME_CENTRE_MM = 0.1


class ImageSizeEstimatedWarning(UserWarning):
    """Cameras without image sizes: they were estimated as twice the principal point."""


def size_looks_swapped(K: torch.Tensor, size: torch.Tensor) -> bool:
    """Whether the (W, H) ``size`` of a camera with (3, 3) intrinsics ``K`` looks like (H, W) (see above)."""
    c = torch.stack([K[0, 2], K[1, 2]])
    off, off_swapped = (c / size - 0.5).abs(), (c / size.flip(0) - 0.5).abs()
    return bool(size[0] != size[1] and off.max() > SWAPPED_SIZE_OFF and off_swapped.max() < SWAPPED_SIZE_NEAR)


def rotation_error(R: torch.Tensor) -> torch.Tensor:
    """(...) the larger of max |R R^T - I| and |det R - 1| of (..., 3, 3) matrices (0 for a rotation)."""
    eye = torch.eye(3, dtype=R.dtype, device=R.device)
    ortho = (R @ R.transpose(-1, -2) - eye).abs().amax(dim=(-1, -2))
    return torch.maximum(ortho, (torch.linalg.det(R) - 1).abs())


def intrinsics_problem(K: torch.Tensor) -> str | None:
    """What is wrong with one (3, 3) intrinsic matrix, or None when it is [[fx, s, cx], [0, fy, cy], [0, 0, 1]]
    with fx, fy > 0."""
    zero_one = float((K[[1, 2, 2, 2], [0, 0, 1, 2]] - K.new_tensor([0.0, 0.0, 0.0, 1.0])).abs().max())
    if zero_one > INTRINSICS_TOLERANCE:
        return f"is not an intrinsic matrix: the bottom row is {K[2].tolist()} and K[1][0] is {float(K[1, 0]):g}"
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        return f"focal lengths must be positive, got fx = {float(K[0, 0]):g}, fy = {float(K[1, 1]):g}"
    if not (K[0, 0] >= MIN_FOCAL_PX and K[1, 1] >= MIN_FOCAL_PX):
        return (f"focal lengths must be at least {MIN_FOCAL_PX:g} px, got fx = {float(K[0, 0]):g}, "
                f"fy = {float(K[1, 1]):g}")
    return None


def camera_spread_mm(R: torch.Tensor, t: torch.Tensor) -> float:
    """Largest distance (mm) of a camera centre from the centres' mean (inf for one camera)."""
    if R.shape[0] < 2:
        return float("inf")
    centres = -torch.einsum("vji,vj->vi", R, t)  # C = -R^T t
    return float((centres - centres.mean(0)).norm(dim=1).max())


def mean_image_up(R: torch.Tensor) -> torch.Tensor:
    """(3,) mean over the (V, 3, 3) world-to-camera rotations of each image's up direction (-y of the
    OpenCV camera axes) in world coordinates; about (0, 0, cos tilt) for upright cameras in a z-up world."""
    return -R[:, 1, :].mean(0)


# ours: values beyond these are no camera's (a typo, or another unit): focal lengths, principal points and image
# sizes in px, translations in mm (1e9 mm = 1000 km)
MAX_PIXELS = 1e7
MAX_TRANSLATION_MM = 1e9
# ours: no camera's focal length is below this (normalised intrinsics have ~1); 1e-200 made det(K) underflow to 0
MIN_FOCAL_PX = 1e-3
# ours: OpenCV distortion coefficients of real lenses stay far below this (strong rational models: tens);
# 1e10 made the undistortion overflow
MAX_DISTORTION_COEFFICIENT = 1e4


def check_camera_arrays(K: torch.Tensor, R: torch.Tensor, t: torch.Tensor, dist: torch.Tensor,
                        image_size: torch.Tensor, names: Sequence[str], source: str = "",
                        size_field: str = "image_size") -> None:
    """The checks of :meth:`Cameras.create` on arrays of the right shapes (errors name the camera;
    ``size_field``: how the source names the image size)."""
    where = source or None
    for field_name, arr in (("K", K), ("R", R), ("t", t), ("dist", dist), ("image_size", image_size)):
        bad = ~torch.isfinite(arr.reshape(arr.shape[0], -1)).all(dim=1)
        if bad.any():
            v = int(torch.nonzero(bad)[0])
            raise DisposeInputError(f"camera '{names[v]}': {field_name} contains NaN or inf", file=where,
                                    field=f"{field_name}[{v}]", fix="give finite calibration values")
    for field_name, arr, limit, unit in (("K", K, MAX_PIXELS, "px"), ("t", t, MAX_TRANSLATION_MM, "mm"),
                                         ("image_size", image_size, MAX_PIXELS, "px")):
        huge = (arr.reshape(arr.shape[0], -1).abs() > limit).any(dim=1)
        if huge.any():  # 1e300 would overflow the squares of the geometry (numpy warnings, then no person found)
            v = int(torch.nonzero(huge)[0])
            raise DisposeInputError(f"camera '{names[v]}': {field_name} holds a value beyond {limit:g} {unit} "
                                    f"({float(arr[v].abs().max()):.3g})", file=where, field=f"{field_name}[{v}]",
                                    fix=f"give {field_name} in {unit} (a typo or a value of another unit?)")
    huge = (dist.abs() > MAX_DISTORTION_COEFFICIENT).any(dim=1)
    if huge.any():
        v = int(torch.nonzero(huge)[0])
        raise DisposeInputError(f"camera '{names[v]}': dist holds a coefficient beyond {MAX_DISTORTION_COEFFICIENT:g} "
                                f"({float(dist[v].abs().max()):.3g}); no lens has such", file=where, field=f"dist[{v}]",
                                fix="give OpenCV's (k1, k2, p1, p2, k3, k4, k5, k6) of the lens")
    err = rotation_error(R)
    for v in range(K.shape[0]):
        problem = intrinsics_problem(K[v])
        if problem is not None:
            raise DisposeInputError(f"camera '{names[v]}': K {problem}", file=where, field=f"K[{v}]",
                                    fix="give K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]] in pixels")
        if float(err[v]) > ROTATION_TOLERANCE:
            raise DisposeInputError(f"camera '{names[v]}': R is not a rotation matrix (|R R^T - I|, |det R - 1| "
                                    f"reach {float(err[v]):.3g})", file=where, field=f"R[{v}]",
                                    fix="give a proper world-to-camera rotation (orthonormal, det +1)")
        if not bool((image_size[v] > 0).all()):
            raise DisposeInputError(f"camera '{names[v]}': image size must be positive, got {image_size[v].tolist()}",
                                    file=where, field=f"image_size[{v}]", fix="give (width, height) in pixels")
    swapped = [v for v in range(K.shape[0]) if size_looks_swapped(K[v], image_size[v])]
    if swapped:
        listed = listed_names(names[v] for v in swapped)
        example = [int(x) for x in image_size[swapped[0]].tolist()]
        warnings.warn(f"{source + ': ' if source else ''}camera(s) {listed}: {size_field} (e.g. {example} of "
                      f"'{names[swapped[0]]}') puts the principal point far from the image centre, and [height, width] "
                      "would centre it: is it given as [height, width]? dispose reads [width, height] in pixels",
                      stacklevel=user_stacklevel())
    upright = R[:, 2, 2] >= -DOWN_LOOKING_COS  # row 2 of R: the optical axis in world coordinates
    up = mean_image_up(R[upright]) if bool(upright.any()) else R.new_tensor([0.0, 0.0, 1.0])
    length = float(up.norm())
    if length > UP_MIN_AGREEMENT and float(up[2]) < UP_MAX_Z_SHARE * length:
        warnings.warn(f"{source + ': ' if source else ''}the cameras' images point up along "
                      f"({', '.join(f'{float(x):+.2f}' for x in up / length)}) in world coordinates, not along +z: "
                      "dispose expects a z-up world (the completion of joints seen in one view and the anatomy "
                      "checks use it); rotate the calibration so that z points up (docs/conventions.md; for cameras "
                      "mounted upright, not all facing one way, `dispose calibration FILE --level --out calib.json` "
                      "does it), unless these cameras are mounted on their side (portrait)", stacklevel=user_stacklevel())
    off_image = [v for v in range(K.shape[0]) if v not in swapped
                 and float((K[v, :2, 2] / image_size[v] - 0.5).abs().max()) > PRINCIPAL_POINT_MAX_OFF]
    if off_image:
        v = off_image[0]
        warnings.warn(f"{source + ': ' if source else ''}camera(s) {listed_names(names[i] for i in off_image)}: the "
                      f"principal point (e.g. ({float(K[v, 0, 2]):.4g}, {float(K[v, 1, 2]):.4g}) px of '{names[v]}') lies "
                      f"near or beyond the edge of its {int(image_size[v, 0])} x {int(image_size[v, 1])} image (its outer "
                      f"{50 - 100 * PRINCIPAL_POINT_MAX_OFF:.0f} %): is K for a larger image (scale fx, fy, cx, cy with "
                      "the image), or normalised (multiply by the image size)? dispose reads K in pixels of the "
                      "detections' images", stacklevel=user_stacklevel())
    spread = camera_spread_mm(R, t)
    if spread < MIN_CAMERA_SPREAD_MM:
        if float(t.norm(dim=1).max()) < MIN_CAMERA_SPREAD_MM or spread >= SAME_CENTRE_MM:
            cause = "are the translations in metres or centimetres? dispose expects millimetres (docs/formats.md)"
        else:  # far-apart translations, one centre -R^T t for all: camera-to-world poses of cameras facing one point
            cause = ("are R and t camera-to-world (t the camera centre)? dispose expects world-to-camera, "
                     "x_cam = R x_world + t: give R^T and -R^T t instead (docs/conventions.md)")
        warnings.warn(f"{source + ': ' if source else ''}the camera centres lie within {spread:.3g} mm of their mean: "
                      f"{cause}", stacklevel=user_stacklevel())


def _as_tensor(value, name: str, dtype: torch.dtype, source: str) -> torch.Tensor:
    """``value`` (array, tensor or nested lists; any strides) as a ``dtype`` tensor; complex or
    non-numeric input is an error naming ``name``."""
    fix = "give real numbers (numpy array, torch tensor or nested lists)"
    try:
        if isinstance(value, torch.Tensor):
            if value.is_complex() or value.dtype == torch.bool:
                raise TypeError(f"{'complex' if value.is_complex() else 'boolean'} {value.dtype}")
            return value.to(dtype)
        arr = np.asarray(value)
        if np.iscomplexobj(arr) or arr.dtype == np.bool_:
            raise TypeError(f"{'complex' if np.iscomplexobj(arr) else 'boolean'} {arr.dtype}")
        return torch.as_tensor(np.ascontiguousarray(arr, dtype=np.float64), dtype=dtype)
    except (TypeError, ValueError) as e:
        raise DisposeInputError(f"{name} is not numeric ({e})", file=source or None, field=name, fix=fix) from None


def _need_shape(arr: torch.Tensor, shape: tuple[int, ...], name: str, source: str, fix: str) -> None:
    """``arr`` must have ``shape`` = (V, ...); the error shows the expected shape with V."""
    if tuple(arr.shape) != shape:
        want = "(V, " + ", ".join(str(n) for n in shape[1:]) + ")"
        raise DisposeInputError(f"{name} has shape {tuple(arr.shape)}, expected {want}", file=source or None,
                                field=name, fix=fix)


@dataclass(frozen=True)
class Cameras:
    """V calibrated cameras.

    Attributes:
        K: (V, 3, 3) intrinsics, pixels.
        R: (V, 3, 3) rotation world -> camera.
        t: (V, 3) translation world -> camera, mm (``x_cam = R X + t``).
        dist: (V, 8) OpenCV distortion ``(k1, k2, p1, p2, k3, k4, k5, k6)``.
        image_size: (V, 2) ``(width, height)`` in pixels.
        names: V camera names.
    """

    K: torch.Tensor
    R: torch.Tensor
    t: torch.Tensor
    dist: torch.Tensor
    image_size: torch.Tensor
    names: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        for name in ("K", "R", "t", "dist", "image_size"):
            if not isinstance(getattr(self, name), torch.Tensor):
                raise DisposeInputError(f"Cameras.{name} is a {type(getattr(self, name)).__name__}, not a torch tensor",
                                        field=name, fix="build cameras from arrays with Cameras.create(K, R, t, dist, "
                                                        "image_size, names), which converts and checks them")
        dims: dict[str, int] = {}
        check_shape(self.K, "V 3 3", dims, "K")
        check_shape(self.R, "V 3 3", dims, "R")
        check_shape(self.t, "V 3", dims, "t")
        check_shape(self.dist, "V 8", dims, "dist")
        check_shape(self.image_size, "V 2", dims, "image_size")
        kinds = {name: getattr(self, name).dtype for name in ("K", "R", "t", "dist")}
        if len(set(kinds.values())) > 1 or self.K.dtype not in (torch.float32, torch.float64):
            raise DisposeInputError("Cameras' K, R, t and dist must share one float32 or float64 dtype, got "
                                    + ", ".join(f"{k} {str(v).replace('torch.', '')}" for k, v in kinds.items()),
                                    field="dtype", fix="build cameras with Cameras.create(..., dtype=...), or "
                                                       "convert with cameras.to(dtype=...)")
        if not self.names:
            object.__setattr__(self, "names", tuple(str(i) for i in range(self.K.shape[0])))
        if len(self.names) != self.K.shape[0]:
            raise ValueError(f"Cameras: {len(self.names)} names for {self.K.shape[0]} cameras")

    # ----------------------------------------------------------------- construction
    @staticmethod
    def create(K, R, t, dist=None, image_size=None, names: Sequence[str] = (),
               dtype: torch.dtype = torch.float64, source: str = "", size_field: str = "image_size") -> "Cameras":
        """Build from array-likes (numpy, torch, nested lists), checked.

        Args:
            K: (V, 3, 3) intrinsics, pixels. R: (V, 3, 3) world-to-camera rotations.
            t: (V, 3) (or (V, 3, 1)) world-to-camera translations, mm.
            dist: (V, 4 | 5 | 8) OpenCV coefficients, or None (no distortion).
            image_size: (V, 2) or one (2,) for all cameras, (width, height) px; None = twice the
                principal point.
            names: V camera names (default "0".."V-1"). source: where the arrays came from (a
                file), named in errors and warnings; size_field: the source's name of the image size.

        Raises :class:`DisposeInputError` (naming the camera and the array) for wrong shapes,
        NaN/inf, a K that is not ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` with fx, fy > 0, an R
        that is not a rotation, or a non-positive image size; warns when the camera centres lie
        within :data:`MIN_CAMERA_SPREAD_MM` of each other (translations in metres?), when a size looks
        like [height, width] (:func:`size_looks_swapped`), and (:class:`ImageSizeEstimatedWarning`) when no
        size is given.
        """
        if dtype not in (torch.float32, torch.float64):
            raise DisposeInputError(f"dtype {dtype} is not supported", field="dtype",
                                    fix="use torch.float64 (the default) or torch.float32")
        K = _as_tensor(K, "K", dtype, source)
        V = K.shape[0] if K.ndim == 3 else 0  # V = 0 never matches: the shape error below
        _need_shape(K, (V, 3, 3), "K", source, "one 3x3 K per camera, stacked: np.stack([K0, K1, ...])")
        if V == 0:
            raise DisposeInputError("no camera (K has shape (0, 3, 3))", file=source or None, field="K",
                                    fix="give at least one camera")
        R = _as_tensor(R, "R", dtype, source)
        _need_shape(R, (V, 3, 3), "R", source, "one 3x3 world-to-camera rotation per camera, stacked")
        t = _as_tensor(t, "t", dtype, source)
        t = t.squeeze(-1) if t.ndim == 3 and t.shape[-1] == 1 else t
        _need_shape(t, (V, 3), "t", source, "one world-to-camera translation (mm) per camera, stacked")
        d = torch.zeros(V, 8, dtype=dtype)
        if dist is not None:
            dist = _as_tensor(dist, "dist", dtype, source)
            given = tuple(dist.shape)
            dist = dist.expand(V, -1) if dist.ndim == 1 else dist  # one set for every camera
            if dist.numel() % max(V, 1) or dist.shape[0] != V or dist.reshape(V, -1).shape[1] not in (4, 5, 8):
                raise DisposeInputError(f"dist has shape {given}", file=source or None, field="dist",
                                        fix="give (V, 4 | 5 | 8) OpenCV coefficients (k1 k2 p1 p2 [k3 ...]), or one "
                                            "set for all cameras")
            dist = dist.reshape(V, -1)
            d[:, : dist.shape[1]] = dist
        if image_size is None:
            # no size known: assume the principal point is at the centre
            image_size = torch.stack([2 * K[:, 0, 2], 2 * K[:, 1, 2]], dim=-1).round()
            w, h = (int(x) for x in image_size[0].tolist())
            warnings.warn(f"{source + ': ' if source else ''}no image size given: taken as twice the principal point "
                          f"({w}x{h} for the first camera); pass image_size=(W, H) in pixels (detections outside it "
                          "count as out of the image)", ImageSizeEstimatedWarning, stacklevel=user_stacklevel())
        size = _as_tensor(image_size, "image_size", dtype, source)
        size = size.expand(V, 2).clone() if size.shape == (2,) else size
        _need_shape(size, (V, 2), "image_size", source, "(width, height) in pixels, per camera or one for all")
        if isinstance(names, str) or (names and len(names) != V):
            raise DisposeInputError(f"{'a string' if isinstance(names, str) else f'{len(names)} names'} for {V} "
                                    "cameras", file=source or None, field="names", fix=f"give a list of {V} names")
        names = tuple(str(n) for n in names) if names else tuple(str(i) for i in range(V))
        repeated = sorted({n for n in names if names.count(n) > 1})
        if repeated:
            raise DisposeInputError(f"camera name(s) {repeated} appear more than once", file=source or None,
                                    field="names", fix="give every camera its own name (detection files are found by it)")
        check_camera_arrays(K, R, t, d, size, names, source, size_field)
        return Cameras(K=K, R=R, t=t, dist=d, image_size=size, names=names)

    @staticmethod
    def from_lookat(eye: torch.Tensor, target: torch.Tensor, focal: float | torch.Tensor,
                    image_size: tuple[int, int], up: Sequence[float] = (0.0, 0.0, 1.0),
                    names: Sequence[str] = (), dtype: torch.dtype = torch.float64) -> "Cameras":
        """Cameras at ``eye`` (V, 3) mm looking at ``target`` (V, 3) mm in a z-up world."""
        eye = torch.as_tensor(eye, dtype=dtype)
        target = torch.as_tensor(target, dtype=dtype).expand_as(eye)
        up_v = torch.as_tensor(up, dtype=dtype).expand_as(eye)
        z = torch.nn.functional.normalize(target - eye, dim=-1)
        x = torch.linalg.cross(z, up_v)
        # a camera looking straight along `up` has no defined roll: pick world x
        degenerate = x.norm(dim=-1, keepdim=True) < 1e-9
        x = torch.where(degenerate, torch.linalg.cross(z, torch.tensor([0.0, 1.0, 0.0], dtype=dtype).expand_as(z)), x)
        x = torch.nn.functional.normalize(x, dim=-1)
        y = torch.linalg.cross(z, x)
        R = torch.stack([x, y, z], dim=1)  # rows are camera axes in world coordinates
        t = -torch.einsum("vij,vj->vi", R, eye)
        V = eye.shape[0]
        f = torch.as_tensor(focal, dtype=dtype).expand(V)
        W, H = image_size
        K = torch.zeros(V, 3, 3, dtype=dtype)
        K[:, 0, 0] = f
        K[:, 1, 1] = f
        K[:, 0, 2] = (W - 1) / 2
        K[:, 1, 2] = (H - 1) / 2
        K[:, 2, 2] = 1
        size = torch.tensor([[W, H]], dtype=dtype).expand(V, 2).clone()
        return Cameras(K=K, R=R, t=t, dist=torch.zeros(V, 8, dtype=dtype), image_size=size, names=tuple(names))

    # ----------------------------------------------------------------- views
    @property
    def num_views(self) -> int:
        return int(self.K.shape[0])

    def __len__(self) -> int:
        return self.num_views

    @property
    def dtype(self) -> torch.dtype:
        return self.K.dtype

    def to(self, device=None, dtype: torch.dtype | None = None) -> "Cameras":
        """A copy on ``device`` with floating tensors in ``dtype``."""
        conv = lambda x: x.to(device=device, dtype=dtype or x.dtype)  # noqa: E731
        return replace(self, K=conv(self.K), R=conv(self.R), t=conv(self.t), dist=conv(self.dist),
                       image_size=conv(self.image_size))

    def subset(self, indices: Sequence[int]) -> "Cameras":
        """The cameras at ``indices``, in that order."""
        idx = torch.as_tensor(list(indices), dtype=torch.long)
        return Cameras(K=self.K[idx], R=self.R[idx], t=self.t[idx], dist=self.dist[idx],
                       image_size=self.image_size[idx], names=tuple(self.names[i] for i in idx.tolist()))

    def with_world_rotation(self, Q: torch.Tensor) -> "Cameras":
        """The same cameras in a world rotated by ``Q`` (3, 3) about its origin (``X_new = Q X``):
        ``R_new = R Q^T``, ``t`` unchanged; projections of ``Q X`` equal those of ``X``."""
        return replace(self, R=self.R @ Q.to(self.R).T)

    def centers(self) -> torch.Tensor:
        """(V, 3) camera centres in world mm: ``C = -R^T t``."""
        return -torch.einsum("vji,vj->vi", self.R, self.t)

    def projection_matrices(self) -> torch.Tensor:
        """(V, 3, 4) ``K [R | t]`` (ignores distortion)."""
        return self.K @ torch.cat([self.R, self.t[..., None]], dim=-1)

    # ----------------------------------------------------------------- projection
    def project(self, points_world: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Project points into every view.

        Args:
            points_world: (*, 3) mm, shared by all views, or (V, *, 3) per view.

        Returns:
            uv: (V, *, 2) pixels; depth: (V, *) mm.
        """
        V = self.num_views
        batch = points_world.shape[:-1]
        flat = points_world.reshape(-1, 3).to(self.dtype)
        uv, depth = project_points(flat, self.K, self.R, self.t, self.dist)
        return uv.reshape(V, *batch, 2), depth.reshape(V, *batch)

    def project_per_view(self, points_world: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Project view-specific points: ``points_world`` (V, *, 3) -> uv (V, *, 2), depth (V, *)."""
        V = self.num_views
        batch = points_world.shape[1:-1]
        flat = points_world.reshape(V, -1, 3).to(self.dtype)
        uv, depth = project_points(flat, self.K, self.R, self.t, self.dist)
        return uv.reshape(V, *batch, 2), depth.reshape(V, *batch)

    def visible_mask(self, points_world: torch.Tensor, margin_px: float = 0.0) -> torch.Tensor:
        """(V, *) True where a (*, 3) world point is in front of a camera and inside its image."""
        uv, depth = self.project(points_world)
        return self.inside_image(uv, margin_px) & (depth > MIN_DEPTH_MM)

    def inside_image(self, uv: torch.Tensor, margin_px: float = 0.0) -> torch.Tensor:
        """(V, *) True where pixels ``uv`` (V, *, 2) lie inside each view's image (minus a margin)."""
        V = self.num_views
        size = self.image_size.reshape(V, *([1] * (uv.dim() - 2)), 2).to(uv.dtype)
        lo = -0.5 + margin_px
        return ((uv >= lo) & (uv <= size - 0.5 - margin_px)).all(dim=-1)

    # ----------------------------------------------------------------- back-projection
    def pixels_to_normalized(self, uv: torch.Tensor) -> torch.Tensor:
        """Undistorted normalised coordinates (V, *, 2) of pixels (V, *, 2)."""
        V = self.num_views
        shape = uv.shape
        flat = uv.reshape(V, -1, 2).to(self.dtype)
        # invert the full 2x2 block: K[1, 0] != 0 after an in-plane image rotation (K' = A K)
        a, b = self.K[:, 0, 0, None], self.K[:, 0, 1, None]
        c, d = self.K[:, 1, 0, None], self.K[:, 1, 1, None]
        du, dv = flat[..., 0] - self.K[:, 0, 2, None], flat[..., 1] - self.K[:, 1, 2, None]
        det = a * d - b * c
        x = (d * du - b * dv) / det
        y = (a * dv - c * du) / det
        xy = undistort_normalized(torch.stack([x, y], dim=-1), self.dist[:, None, :])
        return xy.reshape(shape)

    def undistort_pixels(self, uv: torch.Tensor) -> torch.Tensor:
        """Pixels (V, *, 2) as they would be seen by the same cameras without distortion."""
        V = self.num_views
        xy = self.pixels_to_normalized(uv).reshape(V, -1, 2)
        out = torch.einsum("vij,vpj->vpi", self.K[:, :2, :2], xy) + self.K[:, None, :2, 2]
        return out.reshape(uv.shape)

    def pixels_to_rays(self, uv: torch.Tensor) -> torch.Tensor:
        """Unit world-frame ray directions (V, *, 3) through pixels (V, *, 2), from :meth:`centers`."""
        V = self.num_views
        xy = self.pixels_to_normalized(uv).reshape(V, -1, 2)
        d_cam = torch.cat([xy, torch.ones_like(xy[..., :1])], dim=-1)
        d_world = torch.einsum("vji,vpj->vpi", self.R, d_cam)
        d_world = torch.nn.functional.normalize(d_world, dim=-1)
        return d_world.reshape(*uv.shape[:-1], 3)


def same_cameras(a: Cameras, b: Cameras) -> bool:
    """True when two rigs are the same cameras (same object, or equal K, R, t, dist and image sizes)."""
    if a is b:
        return True
    pairs = zip((a.K, a.R, a.t, a.dist, a.image_size), (b.K, b.R, b.t, b.dist, b.image_size))
    return a.num_views == b.num_views and a.dtype == b.dtype and all(
        x.device == y.device and torch.equal(x, y) for x, y in pairs)


def camera_groups(cameras: Sequence[Cameras]) -> list[list[int]]:
    """Indices of frames grouped by rig (:func:`same_cameras`), in first-seen order."""
    groups: list[list[int]] = []
    for i, cams in enumerate(cameras):
        for g in groups:
            if same_cameras(cameras[g[0]], cams):
                g.append(i)
                break
        else:
            groups.append([i])
    return groups
