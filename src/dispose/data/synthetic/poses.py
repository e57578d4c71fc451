"""Procedural Panoptic-15 human poses from a small kinematic skeleton.

Each person gets a height (uniform in :attr:`BodyConfig.height_mm`), bone lengths
proportional to it (:data:`BONE_RATIOS`, jittered per person, identical left and
right), and joint angles drawn from the ranges of one activity
(:data:`ACTIVITIES`). Forward kinematics builds the pose in the person's own
frame -- forward +x, left +y, up +z, root (mid-hip) above the origin -- and the
pose is lowered until the lower ankle sits at ankle height above the floor
``z = 0`` (for ``sitting`` this puts the hips at chair height). Finally
:func:`place_people` turns each person by a random yaw about the vertical through
its root and moves the root to a random floor position, optionally keeping
people apart.

Angles are in degrees in the configs and radians in code; lengths in mm.

>>> import numpy as np
>>> poses = sample_poses(np.random.default_rng(0), 3, "standing")
>>> poses.shape
(3, 15, 3)
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from dispose.data.synthetic.placement import place_people
from dispose.errors import DisposeInputError

# Panoptic-15 joint indices (see dispose.data.skeletons.PANOPTIC15).
NECK, NOSE, MID_HIP = 0, 1, 2
L_SHOULDER, L_ELBOW, L_WRIST, L_HIP, L_KNEE, L_ANKLE = 3, 4, 5, 6, 7, 8
R_SHOULDER, R_ELBOW, R_WRIST, R_HIP, R_KNEE, R_ANKLE = 9, 10, 11, 12, 13, 14

# Bone length / body height. Means from Drillis & Contini segment ratios, adjusted to
# the Panoptic-15 joint definitions (neck at shoulder level, nose ~ 0.14 H from it),
# which match the mean bone lengths of Panoptic ground truth within ~5%.
BONE_RATIOS: dict[str, float] = {
    "torso": 0.270,          # mid_hip -> neck
    "nose_forward": 0.075,   # neck -> nose, along the head's forward axis
    "nose_up": 0.115,        # neck -> nose, along the head's up axis
    "shoulder_half": 0.095,  # neck -> shoulder
    "upper_arm": 0.170,      # shoulder -> elbow
    "forearm": 0.140,        # elbow -> wrist
    "hip_half": 0.058,       # mid_hip -> hip
    "thigh": 0.240,          # hip -> knee
    "shank": 0.240,          # knee -> ankle
    "ankle_height": 0.039,   # ankle joint above the sole
}

# The bones of PANOPTIC15 (its limb order) and the BONE_RATIOS entry of their length;
# the neck -> nose length is sqrt(nose_forward^2 + nose_up^2).
LIMB_BONES: tuple[str, ...] = ("nose", "torso", "shoulder_half", "upper_arm", "forearm", "hip_half", "thigh",
                               "shank", "shoulder_half", "upper_arm", "forearm", "hip_half", "thigh", "shank")

# Elbows bend the forearm towards the chest's forward axis plus this much of its up axis.
ELBOW_BEND_UP_WEIGHT = 0.3
# A bend direction shorter than this (arm along the bend axis) falls back to the up axis.
DEGENERATE_NORM = 1e-6


@dataclass(frozen=True)
class BodyConfig:
    """Per-person body size.

    Attributes:
        height_mm: body heights are uniform in this range (adults).
        bone_jitter_std: relative std of each bone's length around ``ratio * height``.
        bone_jitter_max: the relative jitter is clipped to +-this.
    """

    height_mm: tuple[float, float] = (1500.0, 1950.0)
    bone_jitter_std: float = 0.03
    bone_jitter_max: float = 0.08


@dataclass(frozen=True)
class ActivityRanges:
    """Uniform ranges ``(lo, hi)`` in degrees of one activity's joint angles.

    Sagittal angles are measured from the limb hanging straight down towards the
    front (shoulder/hip flexion), abduction towards the outside, trunk pitch
    forwards, trunk lean to the left, twist to the left. Left and right limbs draw
    their angles independently from the same range. ``gait_*`` amplitudes (walking)
    add ``amp * sin(phase)`` swings of opposite sign on the two sides.
    ``one_arm_only``: only one random arm uses the shoulder/elbow ranges, the other
    hangs as in standing.
    """

    trunk_pitch: tuple[float, float] = (-5.0, 8.0)
    trunk_lean: tuple[float, float] = (-5.0, 5.0)
    trunk_twist: tuple[float, float] = (-10.0, 10.0)
    head_pitch: tuple[float, float] = (-15.0, 20.0)
    head_yaw: tuple[float, float] = (-40.0, 40.0)
    hip_flex: tuple[float, float] = (-5.0, 8.0)
    hip_abd: tuple[float, float] = (0.0, 8.0)
    knee_flex: tuple[float, float] = (0.0, 10.0)
    shoulder_flex: tuple[float, float] = (-15.0, 25.0)
    shoulder_abd: tuple[float, float] = (3.0, 20.0)
    elbow_flex: tuple[float, float] = (5.0, 40.0)
    gait_hip_amp: float = 0.0
    gait_knee_amp: float = 0.0
    gait_arm_amp: float = 0.0
    one_arm_only: bool = False


STANDING = ActivityRanges()
ACTIVITIES: dict[str, ActivityRanges] = {
    "standing": STANDING,
    "walking": ActivityRanges(trunk_pitch=(0.0, 10.0), hip_flex=(0.0, 5.0), hip_abd=(0.0, 4.0),
                              knee_flex=(5.0, 15.0), shoulder_flex=(-5.0, 5.0), shoulder_abd=(3.0, 12.0),
                              elbow_flex=(10.0, 35.0), gait_hip_amp=22.0, gait_knee_amp=30.0, gait_arm_amp=20.0),
    "bending": ActivityRanges(trunk_pitch=(40.0, 90.0), head_pitch=(-30.0, 10.0), hip_flex=(-5.0, 10.0),
                              knee_flex=(0.0, 25.0), shoulder_flex=(30.0, 100.0), shoulder_abd=(0.0, 20.0),
                              elbow_flex=(0.0, 60.0)),
    "sitting": ActivityRanges(trunk_pitch=(-15.0, 20.0), hip_flex=(75.0, 100.0), hip_abd=(3.0, 20.0),
                              knee_flex=(70.0, 110.0), shoulder_flex=(10.0, 50.0), elbow_flex=(40.0, 100.0)),
    "crouching": ActivityRanges(trunk_pitch=(20.0, 50.0), hip_flex=(85.0, 115.0), hip_abd=(10.0, 30.0),
                                knee_flex=(100.0, 140.0), shoulder_flex=(20.0, 70.0), elbow_flex=(20.0, 90.0)),
    "arms_raised": ActivityRanges(shoulder_flex=(130.0, 180.0), shoulder_abd=(0.0, 30.0), elbow_flex=(0.0, 40.0),
                                  head_pitch=(-30.0, 5.0)),
    "reaching": ActivityRanges(trunk_pitch=(0.0, 25.0), shoulder_flex=(60.0, 110.0), shoulder_abd=(0.0, 30.0),
                               elbow_flex=(0.0, 30.0), one_arm_only=True),
}


def activity_names() -> tuple[str, ...]:
    """The known activities, in :data:`ACTIVITIES` order."""
    return tuple(ACTIVITIES)


def _activity_list(rng: np.random.Generator, n: int, activity: str | Sequence[str] | None) -> list[str]:
    if activity is None:
        names = activity_names()
        return [names[i] for i in rng.integers(0, len(names), size=n)]
    acts = [activity] * n if isinstance(activity, str) else list(activity)
    if len(acts) != n:
        raise DisposeInputError(f"{len(acts)} activities for {n} poses", field="activity",
                                fix="pass one activity name, or one per pose")
    unknown = sorted(set(acts) - set(ACTIVITIES))
    if unknown:
        raise DisposeInputError(f"unknown activities {unknown}", field="activity",
                                fix=f"use one of {list(ACTIVITIES)}")
    return acts


# ----------------------------------------------------------------------------- rotations
def _rot(axis: int, angle: np.ndarray) -> np.ndarray:
    """(n, 3, 3) right-handed rotations by ``angle`` (n,) radians about world axis 0/1/2."""
    c, s = np.cos(angle), np.sin(angle)
    R = np.zeros((angle.shape[0], 3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R[:, axis, axis] = 1.0
    R[:, i, i], R[:, j, j] = c, c
    R[:, i, j], R[:, j, i] = -s, s
    return R


def _limb_dir(sagittal: np.ndarray, abduction: np.ndarray, side: float) -> np.ndarray:
    """(n, 3) unit limb direction in its parent's frame: hanging down, rotated ``sagittal``
    towards +x and ``abduction`` towards the ``side`` (+1 left, -1 right)."""
    return np.stack([np.sin(sagittal) * np.cos(abduction), side * np.sin(abduction),
                     -np.cos(sagittal) * np.cos(abduction)], axis=-1)


def _bend(u: np.ndarray, towards: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotate unit directions ``u`` (n, 3) by ``angle`` (n,) towards ``towards`` (n, 3)."""
    w = towards - np.sum(towards * u, axis=-1, keepdims=True) * u
    norm = np.linalg.norm(w, axis=-1, keepdims=True)
    w = np.where(norm < DEGENERATE_NORM, np.array([0.0, 0.0, 1.0]), w / np.maximum(norm, DEGENERATE_NORM))
    return np.cos(angle)[:, None] * u + np.sin(angle)[:, None] * w


# ----------------------------------------------------------------------------- sampling
_GLOBAL_ANGLES = ("trunk_pitch", "trunk_lean", "trunk_twist", "head_pitch", "head_yaw")
_SIDED_ANGLES = ("hip_flex", "hip_abd", "knee_flex", "shoulder_flex", "shoulder_abd", "elbow_flex")


def _ranges(acts: list[str], key: str) -> tuple[np.ndarray, np.ndarray]:
    """(n,) lower and upper bounds in radians of angle ``key`` for each person's activity."""
    r = np.deg2rad(np.array([getattr(ACTIVITIES[a], key) for a in acts], dtype=float))
    return r[:, 0], r[:, 1]


def _sample_angles(rng: np.random.Generator, acts: list[str]) -> dict[str, np.ndarray]:
    """Joint angles in radians: (n,) for the trunk and head, (n, 2) (left, right) for limbs."""
    n = len(acts)
    out: dict[str, np.ndarray] = {}
    for key in _GLOBAL_ANGLES:
        lo, hi = _ranges(acts, key)
        out[key] = lo + (hi - lo) * rng.random(n)
    for key in _SIDED_ANGLES:
        lo, hi = _ranges(acts, key)
        out[key] = lo[:, None] + (hi - lo)[:, None] * rng.random((n, 2))
    phase, which = rng.random(n), rng.random(n)
    # one-arm activities: the other arm hangs as in standing
    one_arm = np.array([ACTIVITIES[a].one_arm_only for a in acts])
    rest = np.stack([which >= 0.5, which < 0.5], axis=-1) & one_arm[:, None]
    for key in ("shoulder_flex", "elbow_flex"):
        lo, hi = np.deg2rad(getattr(STANDING, key))
        out[key] = np.where(rest, lo + (hi - lo) * rng.random((n, 2)), out[key])
    # walking: opposite hip and arm swings; the knee bends on the trailing leg
    amp = {k: np.deg2rad(np.array([getattr(ACTIVITIES[a], k) for a in acts], dtype=float))[:, None]
           for k in ("gait_hip_amp", "gait_knee_amp", "gait_arm_amp")}
    swing = np.sin(2 * np.pi * phase)[:, None] * np.array([1.0, -1.0])
    out["hip_flex"] = out["hip_flex"] + amp["gait_hip_amp"] * swing
    out["knee_flex"] = out["knee_flex"] + amp["gait_knee_amp"] * np.clip(-swing, 0.0, None)
    out["shoulder_flex"] = out["shoulder_flex"] - amp["gait_arm_amp"] * swing
    return out


def sample_bones(rng: np.random.Generator, n: int, body: BodyConfig = BodyConfig()) -> dict[str, np.ndarray]:
    """Per-person bone lengths in mm, each (n,), plus ``height`` (n,); left = right."""
    height = body.height_mm[0] + (body.height_mm[1] - body.height_mm[0]) * rng.random(n)
    jitter = np.clip(rng.normal(0.0, body.bone_jitter_std, size=(n, len(BONE_RATIOS))),
                     -body.bone_jitter_max, body.bone_jitter_max)
    bones = {k: height * r * (1.0 + jitter[:, i]) for i, (k, r) in enumerate(BONE_RATIOS.items())}
    bones["height"] = height
    return bones


def forward_kinematics(bones: dict[str, np.ndarray], ang: dict[str, np.ndarray]) -> np.ndarray:
    """(n, 15, 3) mm poses in the person frame (forward +x, left +y, up +z, root at the origin)."""
    n = bones["torso"].shape[0]
    X = np.zeros((n, 15, 3))
    R_trunk = _rot(2, ang["trunk_twist"]) @ _rot(1, ang["trunk_pitch"]) @ _rot(0, -ang["trunk_lean"])
    fwd, left, up = R_trunk[:, :, 0], R_trunk[:, :, 1], R_trunk[:, :, 2]
    X[:, NECK] = bones["torso"][:, None] * up
    R_head = R_trunk @ _rot(2, ang["head_yaw"]) @ _rot(1, ang["head_pitch"])
    nose_local = np.stack([bones["nose_forward"], np.zeros(n), bones["nose_up"]], axis=-1)
    X[:, NOSE] = X[:, NECK] + np.einsum("nij,nj->ni", R_head, nose_local)
    for s, (sh, el, wr, hp, kn, an) in enumerate([(L_SHOULDER, L_ELBOW, L_WRIST, L_HIP, L_KNEE, L_ANKLE),
                                                   (R_SHOULDER, R_ELBOW, R_WRIST, R_HIP, R_KNEE, R_ANKLE)]):
        side = 1.0 - 2.0 * s
        X[:, sh] = X[:, NECK] + side * bones["shoulder_half"][:, None] * left
        upper = np.einsum("nij,nj->ni", R_trunk, _limb_dir(ang["shoulder_flex"][:, s], ang["shoulder_abd"][:, s], side))
        X[:, el] = X[:, sh] + bones["upper_arm"][:, None] * upper
        fore = _bend(upper, fwd + ELBOW_BEND_UP_WEIGHT * up, ang["elbow_flex"][:, s])
        X[:, wr] = X[:, el] + bones["forearm"][:, None] * fore
        X[:, hp] = np.array([0.0, side, 0.0]) * bones["hip_half"][:, None]
        thigh = _limb_dir(ang["hip_flex"][:, s], ang["hip_abd"][:, s], side)
        X[:, kn] = X[:, hp] + bones["thigh"][:, None] * thigh
        shank = _limb_dir(ang["hip_flex"][:, s] - ang["knee_flex"][:, s], ang["hip_abd"][:, s], side)
        X[:, an] = X[:, kn] + bones["shank"][:, None] * shank
    return X


def sample_local_poses(rng: np.random.Generator, n: int, activity: str | Sequence[str] | None = None,
                       body: BodyConfig = BodyConfig()) -> np.ndarray:
    """(n, 15, 3) mm poses facing +x with the root above the origin and ankles on the floor.

    Args:
        rng: the random source.
        n: number of people.
        activity: one name of :data:`ACTIVITIES` for all, one per person, or None for
            a uniform draw per person.
        body: height and bone-length distribution.
    """
    acts = _activity_list(rng, n, activity)
    if n == 0:
        return np.zeros((0, 15, 3))
    bones = sample_bones(rng, n, body)
    X = forward_kinematics(bones, _sample_angles(rng, acts))
    lowest = X[:, [L_ANKLE, R_ANKLE], 2].min(axis=1)
    X[..., 2] += (bones["ankle_height"] - lowest)[:, None]
    return X


def sample_poses(rng: np.random.Generator, n: int, activity: str | Sequence[str] | None = None, *,
                 area_mm: tuple[float, float] = (4000.0, 4000.0), center_mm: tuple[float, float] = (0.0, 0.0),
                 min_root_distance_mm: float = 0.0, body: BodyConfig = BodyConfig()) -> np.ndarray:
    """(n, 15, 3) mm world poses (z up) with random yaw and floor position.

    Roots are uniform in the ``area_mm`` (width x, depth y) rectangle around
    ``center_mm``; ``min_root_distance_mm`` > 0 keeps the people apart (see
    :func:`~dispose.data.synthetic.placement.place_people`).
    """
    local = sample_local_poses(rng, n, activity, body)
    return place_people(rng, local, area_mm=area_mm, center_mm=center_mm, min_root_distance_mm=min_root_distance_mm)
