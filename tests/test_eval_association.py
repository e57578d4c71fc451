"""Tests for dispose.evaluation.association: dustbins, -1 ids, mixed edges, completeness."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from dispose.assignment.types import DUSTBIN as ASSIGNMENT_DUSTBIN
from dispose.errors import DisposeInputError
from dispose.evaluation.association import (DUSTBIN, AssociationConfig, AssociationEvaluator,
                                            frame_association)

# three views; GT person id of each detection (-1 = false positive)
IDS = [np.array([0, 1]), np.array([1, 0, -1]), np.array([0])]


def test_dustbin_constant_matches_assignment_layer():
    assert DUSTBIN == ASSIGNMENT_DUSTBIN


def test_frame_hand_computed():
    edges = [[0, 1, 0],     # person 0 in all three views: correct, complete
             [1, 0, -1],    # person 1 in views 0, 1 (dustbin in view 2): correct, complete
             [-1, 2, -1]]   # a lone false positive: wrong (unknown)
    out = frame_association(edges, IDS)
    assert out.correct.tolist() == [True, True, False]
    assert out.with_unknown.tolist() == [False, False, True]
    assert out.mixed.tolist() == [False, False, False]
    assert out.completeness == {0: 1.0, 1: 1.0}


def test_mixed_and_unknown_edges():
    edges = [[0, 0, -1],   # person 0 (view 0) with person 1 (view 1): a swap
             [1, 2, 0]]    # person 1, a false positive and person 0: unknown and mixed
    out = frame_association(edges, IDS)
    assert out.correct.tolist() == [False, False]
    assert out.mixed.tolist() == [True, True]
    assert out.with_unknown.tolist() == [False, True]
    # person 0 detected in 3 views; best edge covers views 0 (edge 0) or 2 (edge 1) -> 1 of 3
    assert out.completeness[0] == pytest.approx(1 / 3)
    assert out.completeness[1] == pytest.approx(1 / 2)


def test_evaluator_rates():
    ev = AssociationEvaluator()
    ev.add_frame([[0, 1, 0], [1, 0, -1]], IDS)            # perfect
    ev.add_frame([[0, 1, 0], [1, 0, -1], [-1, 2, -1]], IDS)  # one wrong edge
    ev.add_frame([[0, 1, -1]], IDS)                       # correct edge, but person 0 misses view 2
    ev.add_frame(np.zeros((0, 3), int), IDS)              # nothing predicted
    r = ev.result()
    assert (r.num_frames, r.num_edges, r.num_correct_edges) == (4, 6, 5)
    assert r.correct_edge_rate == pytest.approx(5 / 6)
    assert r.num_edges_with_unknown == 1 and r.num_edges_mixed == 0
    assert r.num_frames_with_error == 1 and r.frame_error_rate == 0.25
    # imperfect: frame 2 (wrong edge), frame 3 (person 0 incomplete, person 1 missing), frame 4 (all missing)
    assert r.num_frames_imperfect == 3
    assert r.num_persons == 8
    assert r.mean_completeness == pytest.approx((1 + 1 + 1 + 1 + 2 / 3 + 0 + 0 + 0) / 8)
    assert json.dumps(r.to_json_dict(), allow_nan=False)


def test_min_person_views_and_singletons():
    ids = [np.array([0]), np.array([5]), np.array([-1])]
    ev = AssociationEvaluator(AssociationConfig(min_person_views=1))
    ev.add_frame([[0, -1, -1], [-1, 0, -1]], ids)  # singleton edges of matched detections are correct
    r = ev.result()
    assert r.num_correct_edges == 2 and r.num_persons == 2 and r.mean_completeness == 1.0
    r2 = AssociationEvaluator().result()
    assert math.isnan(r2.correct_edge_rate) and math.isnan(r2.frame_error_rate)
    ev = AssociationEvaluator()
    ev.add_frame([[0, -1, -1]], ids)
    assert ev.result().num_persons == 0  # persons seen in one view only are not counted by default


def test_bad_input():
    with pytest.raises(DisposeInputError, match="outside"):
        frame_association([[2, 0, 0]], IDS)
    with pytest.raises(DisposeInputError, match="no real detection"):
        frame_association([[-1, -1, -1]], IDS)
    with pytest.raises(DisposeInputError, match="views"):
        frame_association([[0, 0]], IDS)
    with pytest.raises(DisposeInputError):
        frame_association([[0, 0, 0]], [np.array([-2]), np.array([0]), np.array([0])])
