"""Identity metrics of tracks against ground-truth identities: the identity switches of CLEAR MOT.

Per frame (Bernardin and Stiefelhagen 2008, CLEAR MOT): a ground-truth person keeps the track it was
last matched to when that track is in the frame within ``threshold_mm`` of it (500 mm, as Recall@500) and
was not matched to another person since;
the people and predictions left are then matched one to one by the Hungarian algorithm on the (P, G)
distance matrix (mm; e.g. the mean joint distance), pairs within ``threshold_mm`` only. A ground-truth
person whose new match is another track than the one it was last matched to counts one **identity
switch**; frames where it is not matched do not reset that memory. ``tracks_per_person``: the mean
number of distinct tracks a ground-truth identity was matched to (1.0 = never fragmented).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Sequence

import numpy as np

from dispose.evaluation.pose_metrics import DetectionEvalConfig
from dispose.solvers.tracking import gated_matches

# as Recall@500 (docs/metrics.md): a prediction within this distance of a ground-truth person is that person
MATCH_THRESHOLD_MM = DetectionEvalConfig().recall_threshold_mm


@dataclass(frozen=True)
class IdentityResult:
    """Identity metrics over a sequence of frames."""

    frames: int
    people: int  # distinct ground-truth identities
    person_frames: int  # (frame, ground-truth person) pairs
    matched: int  # (frame, ground-truth person) pairs matched to a prediction
    id_switches: int
    tracks_per_person: float  # mean distinct tracks per ground-truth identity that was matched
    tracks: int  # distinct track ids among the matched predictions

    def to_json_dict(self) -> dict:
        return asdict(self)


def identity_metrics(distances: Sequence[np.ndarray], tracks: Sequence[np.ndarray], gt_ids: Sequence[np.ndarray],
                     threshold_mm: float = MATCH_THRESHOLD_MM) -> IdentityResult:
    """Identity switches of per-frame track ids against ground-truth ids.

    Args:
        distances: per frame in time order, (P, G) mm from each prediction to each ground-truth person.
        tracks: per frame (P,) int track ids of the predictions.
        gt_ids: per frame (G,) int ground-truth identities.
        threshold_mm: a pair farther apart is not matched.
    """
    if not (len(distances) == len(tracks) == len(gt_ids)):
        raise ValueError(f"{len(distances)} distance matrices, {len(tracks)} track arrays, {len(gt_ids)} id arrays")
    last: dict[int, int] = {}  # ground-truth person -> the track it was last matched to
    owner: dict[int, int] = {}  # track -> the ground-truth person it was last matched to
    seen: dict[int, set[int]] = {}
    people: set[int] = set()
    matched = switches = person_frames = 0
    for d, t, g in zip(distances, tracks, gt_ids):
        d, t, g = np.asarray(d, np.float64), np.asarray(t), np.asarray(g)
        if d.shape != (len(t), len(g)):
            raise ValueError(f"distances {d.shape} for {len(t)} predictions and {len(g)} ground-truth people")
        people.update(int(x) for x in g)
        person_frames += len(g)
        near = np.isfinite(d) & (d <= threshold_mm)
        row_of_track = {int(track): r for r, track in enumerate(t)}
        free_rows, free_cols = np.ones(len(t), bool), np.ones(len(g), bool)
        pairs = []
        for c, person in enumerate(g):  # each keeps its last track when that track is still near it and was
            track = last.get(int(person))  # not matched to someone else since
            r = None if track is None or owner.get(track) != int(person) else row_of_track.get(track)
            if r is not None and free_rows[r] and near[r, c]:
                pairs.append((r, c))
                free_rows[r] = free_cols[c] = False
        pairs += gated_matches(np.where(near, d, 0.0), near & free_rows[:, None] & free_cols[None])
        for r, c in pairs:
            person, track = int(g[c]), int(t[r])
            matched += 1
            if person in last and last[person] != track:
                switches += 1
            last[person], owner[track] = track, person
            seen.setdefault(person, set()).add(track)
    per_person = float(np.mean([len(s) for s in seen.values()])) if seen else 0.0
    return IdentityResult(frames=len(distances), people=len(people), person_frames=person_frames, matched=matched,
                          id_switches=switches, tracks_per_person=per_person,
                          tracks=len(set().union(*seen.values())) if seen else 0)
