"""``dispose calibration FILE``: read a calibration, print its cameras and rig, optionally write it natively.

The summary is what one checks before predicting: every camera's image size, focal length and
distortion, its centre in the project's millimetres (z up), and the rig as a whole: its span and the
point the cameras' optical axes pass closest to. A camera that does not see that point (behind it,
or outside its image) often has a rotation given camera-to-world instead of world-to-camera, or a
wrong unit; non-overlapping rigs show it too, so it is a hint, not an error.
"""
from __future__ import annotations

import math
import warnings
from pathlib import Path

import torch

from dispose.cli.common import camera_names, check_output_file, parse_image_size
from dispose.data.calibration import load_selected_cameras, write_native_calibration
from dispose.errors import DisposeInputError
from dispose.geometry import Cameras
from dispose.geometry.rig import LevelingError, camera_span_mm, common_point, horizontal_fov_deg, level_rotation

# ours: a pinhole (OpenCV's model without fisheye) seeing more than this across is most likely a wrong fx
WIDE_FOV_DEG = 150.0


def _summary(cams: Cameras) -> list[str]:
    centres = cams.centers().double()
    point = common_point(cams)
    seen = cams.visible_mask(point.to(cams.dtype)[None])[:, 0] if point is not None else None
    fov = horizontal_fov_deg(cams)
    w = max(10, *(len(n) for n in cams.names))
    rows = [f"{'camera':>{w}} {'W x H px':>11} {'fx px':>8} {'fy px':>8} {'FOV deg':>7} {'distortion':>10} "
            f"{'centre x, y, z mm':>26} {'to common point mm':>18} {'sees it':>7}"]
    for v, name in enumerate(cams.names):
        width, height = (int(round(x)) for x in cams.image_size[v].tolist())
        dist = cams.dist[v].abs().max().item()
        centre = " ".join(f"{round(c):8d}" for c in centres[v].tolist())
        far = "" if point is None else f"{(centres[v] - point).norm().item():.0f}"
        rows.append(f"{name:>{w}} {f'{width} x {height}':>11} {cams.K[v, 0, 0].item():8.1f} "
                    f"{cams.K[v, 1, 1].item():8.1f} {fov[v].item():7.1f} {'yes' if dist > 0 else 'none':>10} "
                    f"{centre:>26} {far:>18} {'' if seen is None else ('yes' if seen[v] else 'NO'):>7}")
    span = camera_span_mm(cams.R, cams.t)
    rows.append(f"{cams.num_views} cameras; the centres span {span:.0f} mm; "
                + ("their optical axes are near-parallel (no common point)" if point is None else
                   "the optical axes pass closest to ({}, {}, {}) mm".format(*(round(c) for c in point.tolist()))))
    if seen is not None and not bool(seen.all()):
        blind = [n for n, s in zip(cams.names, seen.tolist()) if not s]
        rows.append(f"note: camera(s) {', '.join(blind)} do not see that point (behind the camera or outside "
                    "its image): if the cameras should overlap there, check that R and t are world-to-camera "
                    "(x_cam = R X + t) and the length unit (docs/conventions.md)")
    wide = [n for n, f in zip(cams.names, fov.tolist()) if f > WIDE_FOV_DEG]
    if wide:
        rows.append(f"note: camera(s) {', '.join(wide)} see more than {WIDE_FOV_DEG:g} deg across as pinholes: "
                    "check fx (pixels of this image size) and, for a fisheye lens, that it is not modelled here")
    return rows


def run(args) -> int:
    options = {}
    size = parse_image_size(args.image_size)
    if size:
        options["image_size"] = size
    if args.setup:
        options["setup"] = args.setup
    if args.units:
        options["units"] = args.units
    out = check_output_file(args.out, "--out", inputs=[args.calibration]) if args.out else None
    with warnings.catch_warnings():
        if args.level:  # the reader's "not z up" warning: --level is the fix it names
            warnings.filterwarnings("ignore", message=".*in world coordinates, not along \\+z")
        cams, _, _ = load_selected_cameras(args.calibration, camera_names(args.cameras), **options)
    if args.level:
        try:
            Q = level_rotation(cams.R)
        except LevelingError as e:
            raise DisposeInputError(str(e), file=args.calibration, field="--level",
                                    fix="rotate the calibration yourself (docs/conventions.md), or drop --level")
        angle = math.degrees(math.acos(max(-1.0, min(1.0, (float(torch.trace(Q)) - 1) / 2))))
        cams = cams.with_world_rotation(Q)
        heights = cams.centers()[:, 2]
        levelled = {"source": str(Path(args.calibration).resolve()), "rotation": Q.tolist(), "angle_deg": angle,
                    "convention": "X_new = rotation @ X_file (mm), about the file's origin"}
        print(f"levelled: the world turned by {angle:.1f} deg so that z points up (X_new = Q X, Q = "
              f"{[[round(float(v), 8) for v in row] for row in Q]}; --out stores it as \"levelled\"); the origin "
              f"stays the file's: the cameras are {float(heights.min()):.0f} to {float(heights.max()):.0f} mm above "
              "it (a first-camera world puts camera 1 at 0, people's heights are relative to it)")
    print(f"{args.calibration}:")
    for row in _summary(cams):
        print(row)
    if out is not None:
        write_native_calibration(cams, out, {"levelled": levelled} if args.level else None)
        print(f"wrote {out} (native format, mm)")
    return 0
