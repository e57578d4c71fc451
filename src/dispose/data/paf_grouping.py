"""Greedy OpenPose part-affinity grouping of unassigned BODY25 candidates into people.

Cao et al.'s bottom-up parsing (CVPR 2017), on precomputed PAF scores (the 4D
Association files store, per limb A->B, the integrated affinity of every candidate
pair, so no line integral is computed here):

1. For each limb in BODY25 PAF order, sort the candidate pairs by PAF score
   (descending), drop pairs at or below ``paf_threshold``, and accept a pair only if
   neither endpoint is already used *for this limb* (at most min(n_A, n_B) pairs).
2. Each accepted pair joins the person subsets that already hold one of its
   endpoints: one such subset gets the missing endpoint; two subsets with disjoint
   joints are merged; a pair touching no subset starts a new person (except for the
   redundant shoulder-ear limbs, which only complete existing people).
3. A person's score is the sum of its candidates' scores and its accepted PAF scores;
   people with fewer than ``min_joints`` joints or a mean score (score / joints)
   below ``min_mean_score`` are dropped.

Unlike the demo, a slot that already holds a different candidate is never overwritten
(the earlier, higher-affinity assignment wins), and a person never takes a candidate
that another person already holds, so each candidate belongs to at most one person.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from dispose.data.skeletons import BODY25, to_panoptic15
from dispose.errors import DisposeInputError


@dataclass(frozen=True)
class PafGroupingConfig:
    """Thresholds of the greedy grouping (defaults: the OpenPose CVPR 2017 Python demo)."""

    paf_threshold: float = 0.05  # OpenPose demo: thre2, minimum limb affinity
    min_joints: int = 4  # OpenPose demo: people with < 4 parts are deleted
    min_mean_score: float = 0.4  # OpenPose demo: people with score/parts < 0.4 are deleted
    min_candidate_score: float = 0.0  # candidates at or below are ignored (the exporter already thresholds)
    # limbs (indices into BODY25.limbs) that never start a new person: shoulder->ear (2->17, 5->18),
    # as OpenPose's redundant ear connections.
    no_new_person_limbs: tuple[int, ...] = (10, 14)


@dataclass(eq=False)  # identity: people.remove() must remove this person, not an equal one
class _Person:
    joints: list[int]  # 25 candidate indices, one per joint type, -1 = none (a list: tiny, scalar access)
    score: float
    count: int


def _limb_pairs(paf: np.ndarray, valid_a: list[bool], valid_b: list[bool], threshold: float
                ) -> list[tuple[int, int, float]]:
    """Greedy one-to-one pairs ``(i, j, score)`` of one limb by descending PAF score.

    Plain Python on purpose: a limb has a handful of candidates, where numpy's per-call
    overhead dominates. Ties keep row-major order.
    """
    rows = paf.tolist()
    pairs = [(-score, i, j) for i, row in enumerate(rows) if valid_a[i]
             for j, score in enumerate(row) if valid_b[j] and score > threshold]
    pairs.sort()
    used_a, used_b, out = set(), set(), []
    limit = min(sum(valid_a), sum(valid_b))
    for neg, i, j in pairs:
        if i in used_a or j in used_b:
            continue
        used_a.add(i)
        used_b.add(j)
        out.append((i, j, -neg))
        if len(out) >= limit:
            break
    return out


def _check_inputs(candidates: Sequence[np.ndarray], pafs: Sequence[np.ndarray]) -> list[np.ndarray]:
    if len(candidates) != BODY25.num_joints or len(pafs) != len(BODY25.limbs):
        raise DisposeInputError(f"need {BODY25.num_joints} candidate arrays and {len(BODY25.limbs)} PAF matrices, "
                                f"got {len(candidates)} and {len(pafs)}", field="candidates/pafs",
                                fix="pass BODY25 candidates and PAFs in PAF order")
    cands = [np.asarray(c, dtype=np.float64).reshape(-1, 3) for c in candidates]
    for k, (a, b) in enumerate(BODY25.limbs):
        if np.shape(pafs[k]) != (len(cands[a]), len(cands[b])):
            raise DisposeInputError(f"PAF {k} ({a}->{b}) has shape {np.shape(pafs[k])}, expected "
                                    f"({len(cands[a])}, {len(cands[b])})", field=f"pafs[{k}]",
                                    fix="one row per candidate of A, one column per candidate of B")
    return cands


def _add_pair(people: list[_Person], a: int, b: int, i: int, j: int, paf: float, scores: list[list[float]],
              may_start: bool) -> None:
    hits = [p for p in people if p.joints[a] == i or p.joints[b] == j]
    if len(hits) >= 2 and not any(x >= 0 and y >= 0 for x, y in zip(hits[0].joints, hits[1].joints)):
        first, second = hits[0], hits[1]
        first.joints = [max(x, y) for x, y in zip(first.joints, second.joints)]  # disjoint: -1 takes the other
        first.score += second.score + paf
        first.count += second.count
        people.remove(second)
        return
    if hits:
        person, others, added = hits[0], hits[1:], False
        for joint, cand in ((a, i), (b, j)):
            # never take a candidate that another (unmergeable) person already holds
            if person.joints[joint] < 0 and not any(o.joints[joint] == cand for o in others):
                person.joints[joint] = cand
                person.score += scores[joint][cand]
                person.count += 1
                added = True
        if added:
            person.score += paf
        return
    if may_start:
        joints = [-1] * BODY25.num_joints
        joints[a], joints[b] = i, j
        people.append(_Person(joints, scores[a][i] + scores[b][j] + paf, 2))


def group_body25(candidates: Sequence[np.ndarray], pafs: Sequence[np.ndarray],
                 config: PafGroupingConfig = PafGroupingConfig()) -> np.ndarray:
    """Group BODY25 candidates into people with the greedy OpenPose PAF assignment.

    Args:
        candidates: 25 arrays (n_j, 3) ``(x_px, y_px, score)``, one per BODY25 joint type.
        pafs: 26 arrays (n_A, n_B) of limb affinities in ``BODY25.limbs`` order.
        config: thresholds.

    Returns:
        (N, 25, 3) people ``(x_px, y_px, score)``, missing joints all zero, sorted by
        decreasing person score.
    """
    cands = _check_inputs(candidates, pafs)
    scores = [c[:, 2].tolist() for c in cands]
    valid = [[s > config.min_candidate_score for s in sc] for sc in scores]
    people: list[_Person] = []
    for k, (a, b) in enumerate(BODY25.limbs):
        paf = np.asarray(pafs[k], dtype=np.float64)
        for i, j, score in _limb_pairs(paf, valid[a], valid[b], config.paf_threshold):
            _add_pair(people, a, b, i, j, score, scores, k not in config.no_new_person_limbs)
    kept = [p for p in people if p.count >= config.min_joints and p.score / p.count >= config.min_mean_score]
    kept.sort(key=lambda p: -p.score)
    out = np.zeros((len(kept), BODY25.num_joints, 3))
    for n, person in enumerate(kept):
        for joint, cand in enumerate(person.joints):
            if cand >= 0:
                out[n, joint] = cands[joint][cand]
    return out


def group_body25_panoptic15(candidates: Sequence[np.ndarray], pafs: Sequence[np.ndarray],
                            config: PafGroupingConfig = PafGroupingConfig()) -> np.ndarray:
    """:func:`group_body25`, converted to Panoptic-15: (N, 15, 3) ``(x_px, y_px, score)``."""
    return to_panoptic15(group_body25(candidates, pafs, config), "body25")
