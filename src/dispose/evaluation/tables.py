"""Result tables in the layout of the paper's tables, as markdown or aligned plain text.

Values are printed in percent (AP, recall, PCP) or mm (MPJPE, MDE); a missing
method/dataset or a non-finite value prints as ``--``, as in the paper.

>>> from dispose.evaluation.root_metrics import RootEvalResult
>>> r = RootEvalResult({25: .05, 50: .86, 75: .98, 100: .99, 125: .995, 150: .997}, {}, .8, .999, 35.4, 10, 12)
>>> print(format_root_table({"Ours": r}))
| Method | AP25 | AP50 | AP100 | AP150 | Recall@500 | MDE |
|---|---|---|---|---|---|---|
| Ours | 5.00 | 86.00 | 99.00 | 99.70 | 99.90 | 35.40 |
"""
from __future__ import annotations

import math
from typing import Mapping, Sequence

from dispose.checks import check_choice
from dispose.evaluation.association import AssociationResult
from dispose.evaluation.pcp import PcpResult
from dispose.evaluation.pose_metrics import PoseEvalResult
from dispose.evaluation.root_metrics import RootEvalResult

STYLES = ("markdown", "text")
MISSING = "--"  # the paper's placeholder for a value that is not reported
PANOPTIC_AP_COLUMNS: tuple[float, ...] = (25, 50, 100, 150)  # paper Table "panoptic_main"


def _fmt(value: float | None, decimals: int, scale: float = 1.0) -> str:
    if value is None or not math.isfinite(value):
        return MISSING
    return f"{value * scale:.{decimals}f}"


def render_table(header: Sequence[str], rows: Sequence[Sequence[str]], style: str = "markdown") -> str:
    """Render a header and rows of strings as a markdown table or as space-aligned plain text."""
    check_choice(style, STYLES, "style", "table style")
    if style == "markdown":
        lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        return "\n".join(lines)
    widths = [max(len(str(c)) for c in col) for col in zip(header, *rows)]
    def line(cells):
        return "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths)))
    return "\n".join([line(header), "  ".join("-" * w for w in widths)] + [line(r) for r in rows])


def _ap_key(ap: Mapping[float, float], t: float) -> float | None:
    for k, v in ap.items():
        if float(k) == float(t):
            return v
    return None


def _label(t: float) -> str:
    return str(int(t)) if float(t).is_integer() else str(t)


def format_pose_table(results: Mapping[str, PoseEvalResult], thresholds: Sequence[float] = PANOPTIC_AP_COLUMNS,
                      style: str = "markdown", decimals: int = 2, include_map: bool = False) -> str:
    """Pose table rows: Method | AP@t ... | [mAP] | Recall@500 | MPJPE (paper Table "panoptic_main")."""
    header = ["Method"] + [f"AP{_label(t)}" for t in thresholds] + (["mAP"] if include_map else []) \
        + ["Recall@500", "MPJPE"]
    rows = []
    for name, r in results.items():
        cells = [_fmt(_ap_key(r.ap, t), decimals, 100) for t in thresholds]
        cells += [_fmt(r.map, decimals, 100)] if include_map else []
        rows.append([name] + cells + [_fmt(r.recall500, decimals, 100), _fmt(r.mpjpe, decimals)])
    return render_table(header, rows, style)


def format_root_table(results: Mapping[str, RootEvalResult], thresholds: Sequence[float] = PANOPTIC_AP_COLUMNS,
                      style: str = "markdown", decimals: int = 2, include_map: bool = False) -> str:
    """Root table rows: Method | AP@t ... | [mAP] | Recall@500 | MDE (paper Tables "abl_diffusion", ...)."""
    header = ["Method"] + [f"AP{_label(t)}" for t in thresholds] + (["mAP"] if include_map else []) \
        + ["Recall@500", "MDE"]
    rows = []
    for name, r in results.items():
        cells = [_fmt(_ap_key(r.ap, t), decimals, 100) for t in thresholds]
        cells += [_fmt(r.map, decimals, 100)] if include_map else []
        rows.append([name] + cells + [_fmt(r.recall500, decimals, 100), _fmt(r.mde, decimals)])
    return render_table(header, rows, style)


def format_root_pose_table(root: Mapping[str, RootEvalResult], pose: Mapping[str, PoseEvalResult],
                           style: str = "markdown", decimals: int = 2) -> str:
    """Rows: Method | Root mAP | Root Rec. | MDE | Pose mAP | Pose Rec. | MPJPE (paper Table "diff_cam_arr")."""
    header = ["Method", "Root mAP", "Root Rec.", "MDE", "Pose mAP", "Pose Rec.", "MPJPE"]
    rows = []
    for name in list(dict.fromkeys([*root, *pose])):
        r, p = root.get(name), pose.get(name)
        rows.append([name,
                     _fmt(r.map if r else None, decimals, 100), _fmt(r.recall500 if r else None, decimals, 100),
                     _fmt(r.mde if r else None, decimals),
                     _fmt(p.map if p else None, decimals, 100), _fmt(p.recall500 if p else None, decimals, 100),
                     _fmt(p.mpjpe if p else None, decimals)])
    return render_table(header, rows, style)


def _pcp_cells(r: PcpResult | None, decimals: int, num_actors: int) -> list[str]:
    if r is None:
        return [MISSING] * (num_actors + 1)
    return [_fmt(r.actor_pcp.get(a), decimals, 100) for a in range(num_actors)] + [_fmt(r.average, decimals, 100)]


def format_pcp_table(results: Mapping[str, PcpResult], campus_results: Mapping[str, PcpResult] | None = None,
                     style: str = "markdown", decimals: int = 1, num_actors: int = 3) -> str:
    """PCP rows: Method | Act 1..3 | Avg. (then the same for Campus when given), paper Table "shelf_campus".

    ``results`` are the Shelf results (or any single dataset); ``campus_results``, if given, add
    the Campus columns. A method missing from one dataset prints ``--``.
    """
    acts = [f"Act {a + 1}" for a in range(num_actors)] + ["Avg."]
    if campus_results is None:
        header = ["Method"] + acts
        rows = [[name] + _pcp_cells(r, decimals, num_actors) for name, r in results.items()]
        return render_table(header, rows, style)
    header = ["Method"] + [f"Shelf {c}" for c in acts] + [f"Campus {c}" for c in acts]
    names = list(dict.fromkeys([*results, *campus_results]))
    rows = [[n] + _pcp_cells(results.get(n), decimals, num_actors) + _pcp_cells(campus_results.get(n), decimals,
                                                                                num_actors) for n in names]
    return render_table(header, rows, style)


def format_bone_group_table(results: Mapping[str, PcpResult], style: str = "markdown", decimals: int = 1) -> str:
    """Rows: Method | Head | Torso | Upper arms | Lower arms | Upper legs | Lower legs | Recall@500."""
    groups = list(next(iter(results.values())).bone_group_pcp) if results else []
    header = ["Method"] + groups + ["Recall@500"]
    rows = [[n] + [_fmt(r.bone_group_pcp[g], decimals, 100) for g in groups] + [_fmt(r.recall500, decimals, 100)]
            for n, r in results.items()]
    return render_table(header, rows, style)


def format_association_table(result: AssociationResult, style: str = "markdown", decimals: int = 1) -> str:
    """The paper's association-error table: correctly associated hyperedges, frames with >= 1 wrong one."""
    rows = [["Correctly associated hyperedges", _fmt(result.correct_edge_rate, decimals, 100) + "%"],
            ["Frames with >= 1 wrong association", _fmt(result.frame_error_rate, decimals, 100) + "%"]]
    return render_table(["Metric", "Value"], rows, style)
