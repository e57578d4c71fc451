"""Tests for dispose.evaluation.tables."""
from __future__ import annotations

import math

import pytest

from dispose.errors import DisposeInputError
from dispose.evaluation.association import AssociationResult
from dispose.evaluation.pcp import PcpResult
from dispose.evaluation.pose_metrics import PoseEvalResult
from dispose.evaluation.root_metrics import RootEvalResult
from dispose.evaluation.tables import (format_association_table, format_bone_group_table, format_pcp_table,
                                       format_pose_table, format_root_pose_table, format_root_table, render_table)

AP = {25: 0.8268, 50: 0.9871, 75: 0.99, 100: 0.9959, 125: 0.998, 150: 0.9981}


def _pose(mpjpe=18.91) -> PoseEvalResult:
    return PoseEvalResult(AP, {t: 0.99 for t in AP}, 0.96, 0.999, mpjpe, 100, 120)


def _pcp(values, average) -> PcpResult:
    return PcpResult("shelf", "voxelpose", tuple(range(len(values))), dict(enumerate(values)), average,
                     {a: (v,) * 10 for a, v in enumerate(values)},
                     {"Head": 0.9, "Torso": 1.0, "Upper arms": 0.95, "Lower arms": 0.8, "Upper legs": 1.0,
                      "Lower legs": 0.99}, 0.98, 0.97, {a: 1 for a in range(len(values))}, 3)


def test_pose_table_markdown():
    text = format_pose_table({"Ours": _pose(), "Broken": _pose(math.inf)})
    lines = text.splitlines()
    assert lines[0] == "| Method | AP25 | AP50 | AP100 | AP150 | Recall@500 | MPJPE |"
    assert lines[1] == "|---|---|---|---|---|---|---|"
    assert lines[2] == "| Ours | 82.68 | 98.71 | 99.59 | 99.81 | 99.90 | 18.91 |"
    assert lines[3].endswith("| -- |")
    with_map = format_pose_table({"Ours": _pose()}, thresholds=(25,), include_map=True)
    assert with_map.splitlines()[2] == "| Ours | 82.68 | 96.00 | 99.90 | 18.91 |"


def test_root_tables():
    root = RootEvalResult(AP, {}, 0.8, 0.999, 35.4, 10, 12)
    assert format_root_table({"R": root}).splitlines()[2] == "| R | 82.68 | 98.71 | 99.59 | 99.81 | 99.90 | 35.40 |"
    both = format_root_pose_table({"A": root}, {"A": _pose(), "B": _pose()}).splitlines()
    assert both[2] == "| A | 80.00 | 99.90 | 35.40 | 96.00 | 99.90 | 18.91 |"
    assert both[3] == "| B | -- | -- | -- | 96.00 | 99.90 | 18.91 |"


def test_pcp_tables_and_text_style():
    shelf = {"Ours": _pcp([0.995, 0.941, 0.978, 0.5], 0.971)}
    campus = {"Ours": _pcp([0.988, 0.937, 0.943], 0.956), "Other": _pcp([1, 1, 1], 1.0)}
    single = format_pcp_table(shelf).splitlines()
    assert single[0] == "| Method | Act 1 | Act 2 | Act 3 | Avg. |"
    assert single[2] == "| Ours | 99.5 | 94.1 | 97.8 | 97.1 |"
    combined = format_pcp_table(shelf, campus).splitlines()
    assert combined[2] == "| Ours | 99.5 | 94.1 | 97.8 | 97.1 | 98.8 | 93.7 | 94.3 | 95.6 |"
    assert combined[3] == "| Other | -- | -- | -- | -- | 100.0 | 100.0 | 100.0 | 100.0 |"
    text = format_pcp_table(shelf, style="text").splitlines()
    assert text[0].split() == ["Method", "Act", "1", "Act", "2", "Act", "3", "Avg."]
    assert len({len(line) for line in text}) == 1  # aligned columns
    bones = format_bone_group_table(shelf).splitlines()
    assert bones[0] == "| Method | Head | Torso | Upper arms | Lower arms | Upper legs | Lower legs | Recall@500 |"
    assert bones[2] == "| Ours | 90.0 | 100.0 | 95.0 | 80.0 | 100.0 | 99.0 | 98.0 |"


def test_association_table_and_bad_style():
    r = AssociationResult(2580, 8831, 8769, 10, 52, 8769 / 8831, 255, 255 / 2580, 8000, 0.99, 300, 300 / 2580)
    lines = format_association_table(r).splitlines()
    assert lines[2] == "| Correctly associated hyperedges | 99.3% |"
    assert lines[3] == "| Frames with >= 1 wrong association | 9.9% |"
    with pytest.raises(DisposeInputError, match="style"):
        render_table(["a"], [["1"]], style="latex")
