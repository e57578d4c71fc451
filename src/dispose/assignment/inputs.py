"""Stage I inputs: frames -> candidates + root hypergraph (:func:`prepare_frames`) -> one flat batch
(:func:`collate`) with the rendered keypoint canvas. Shapes: see :mod:`dispose.assignment.model`.
"""
from __future__ import annotations

import warnings

from dataclasses import dataclass
from typing import Sequence

import torch

from dispose.assignment.candidates import SHOULDERS, DetectionCandidates, candidates_from_detections
from dispose.assignment.config import DetectionNodeConfig, Stage1Config
from dispose.assignment.denoiser import HypergraphLayout
from dispose.assignment.hypergraph import build_hypergraphs
from dispose.assignment.node_features import NodeInputs, node_inputs_from_detections
from dispose.assignment.sinkhorn import EdgeSupport
from dispose.assignment.types import DUSTBIN, Hypergraph
from dispose.data.frames import Frame
from dispose.data.heatmaps import render_heatmaps
from dispose.data.skeletons import PANOPTIC15
from dispose.errors import DisposeInputError
from dispose.geometry import Cameras, camera_groups


@dataclass(frozen=True)
class FrameGraph:
    """The model's input for one frame: the root hypergraph and its nodes (all float64 on the CPU).

    Attributes:
        edges: (E, V) long, node index within each view or DUSTBIN.
        cue: (E,) z_e in [0, 1].
        num_nodes: V node counts.
        node_xy: (M, 2) root px; node_score: (M,) root score; node_pose: (M, J, 3) the node's
            detection (px, px, score); node_view: (M,) long. Nodes are view-major.
        image_size: (V, 2) (W, H) px.
    """

    edges: torch.Tensor
    cue: torch.Tensor
    num_nodes: tuple[int, ...]
    node_xy: torch.Tensor
    node_score: torch.Tensor
    node_pose: torch.Tensor
    node_view: torch.Tensor
    image_size: torch.Tensor

    @property
    def num_views(self) -> int:
        return len(self.num_nodes)


@dataclass(frozen=True)
class PreparedFrame:
    """A frame ready for Stage I: its :class:`FrameGraph`, the hypergraph (for decoding), the
    cameras and ``det_index[v]`` (N_v,) long, the detection row of each node of view v."""

    graph: FrameGraph
    hypergraph: Hypergraph
    cameras: Cameras
    det_index: tuple[torch.Tensor, ...]


def _top_candidates(c: DetectionCandidates, k: int) -> DetectionCandidates:
    """Keep at most ``k`` candidates per view (highest root scores), in detection order; warns when
    a view has more (those people cannot be found in that view)."""
    most = max((int(s.shape[0]) for s in c.score), default=0)
    if most > k:
        warnings.warn(f"a view has more than {k} root candidates; Stage I keeps the {k} highest-scoring per view "
                      f"(nodes.max_nodes_per_view, the release's K = {k} slots), so people beyond {k} per view are "
                      "left to the pipeline's matching of left-over detections: on the 31-camera Panoptic dome it "
                      "found all of 20 people per frame, on a synthetic 8-camera field of 12 players 65 px tall "
                      "120 of 120 with 6 of 939 detections given to the wrong player, where mvpose gave none "
                      "(docs/results.md, \"Crowds beyond the slots\"); compose and mvpose have no such cap",
                      stacklevel=4)
    parts = []
    for xy, s, p, i in zip(c.xy, c.score, c.pose, c.index):
        keep = torch.sort(torch.topk(s, k).indices).values if s.shape[0] > k else torch.arange(s.shape[0])
        parts.append((xy[keep], s[keep], p[keep], i[keep]))
    return DetectionCandidates(*(tuple(x) for x in zip(*parts))) if parts else c


def _frame_candidates(frame: Frame, cfg: Stage1Config) -> DetectionCandidates:
    cams = frame.cameras
    if len(frame.views) != cams.num_views:
        raise DisposeInputError(f"frame {frame.index} has {len(frame.views)} views but {cams.num_views} cameras",
                                field="Frame.views", fix="give one ViewDetections per camera")
    nodes = cfg.nodes
    shoulders = SHOULDERS if nodes.single_hip_fallback else None
    cand = candidates_from_detections(frame.views, nodes.root_joint, nodes.min_score, shoulder_joints=shoulders,
                                      hip_shoulder_ratio=nodes.hip_shoulder_ratio)
    return _top_candidates(cand, cfg.nodes.max_nodes_per_view)


def _prepared(cams: Cameras, cand: DetectionCandidates, hg: Hypergraph) -> PreparedFrame:
    J = cand.pose[0].shape[1] if cand.pose else PANOPTIC15.num_joints
    pose = torch.cat(cand.pose) if cand.pose else torch.zeros(0, J, 3, dtype=torch.float64)
    graph = FrameGraph(edges=hg.edges, cue=hg.cue.double(), num_nodes=hg.num_nodes,
                       node_xy=hg.node_uv[:, 0].double(), node_score=hg.node_score[:, 0].double(),
                       node_pose=pose.double(), node_view=hg.node_view,
                       image_size=cams.image_size.detach().double().cpu())
    return PreparedFrame(graph, hg, cams, cand.index)


def prepare_frame(frame: Frame, cfg: Stage1Config = Stage1Config()) -> PreparedFrame:
    """Candidates (detection mid-hips) and the pruned root hypergraph of one frame."""
    return prepare_frames([frame], cfg)[0]


def prepare_frames(frames: Sequence[Frame], cfg: Stage1Config = Stage1Config()) -> list[PreparedFrame]:
    """:func:`prepare_frame` of many frames; the hypergraphs of frames of one rig are built in one
    pass (:func:`~dispose.assignment.hypergraph.build_hypergraphs`, same result, less overhead)."""
    cands = [_frame_candidates(f, cfg) for f in frames]
    out: list[PreparedFrame | None] = [None] * len(frames)
    for group in camera_groups([f.cameras for f in frames]):
        cams = frames[group[0]].cameras
        graphs = build_hypergraphs(cams, [[xy[:, None] for xy in cands[i].xy] for i in group],
                                   [[s[:, None] for s in cands[i].score] for i in group], cfg.hypergraph)
        for i, hg in zip(group, graphs):
            out[i] = _prepared(frames[i].cameras, cands[i], hg)
    return out  # type: ignore[return-value]


@dataclass(frozen=True)
class Stage1Batch:
    """B frames flattened into one hypergraph.

    Attributes:
        support: local edges (E, V_max) with ``edge_batch`` and (B, V_max) node counts.
        layout: incidences of the global edges (built once, reused by every denoiser call).
        cue: (E,) float32.
        node_inputs: padded nodes of the B x V flattened views (frame-major, view-major).
        canvas: (sum_b V_b, J, Hc, Wc) rendered keypoint heatmaps of the flattened views.
        edge_offsets: B + 1 edge offsets of the frames (frame b = edges[o_b : o_b+1]).
    """

    support: EdgeSupport
    layout: HypergraphLayout
    cue: torch.Tensor
    node_inputs: NodeInputs
    canvas: torch.Tensor
    edge_offsets: tuple[int, ...]

    @property
    def num_frames(self) -> int:
        return len(self.edge_offsets) - 1


def render_canvas(node_pose: torch.Tensor, view_index: torch.Tensor, image_size: torch.Tensor, num_views: int,
                  cfg: DetectionNodeConfig) -> torch.Tensor:
    """(V', J, Hc, Wc) heatmaps of the nodes' detections (M, J, 3) px on each flattened view's canvas.

    ``view_index`` (M,) is each node's flattened view, ``image_size`` (V', 2) px.
    """
    Wc, Hc = cfg.canvas_size
    M, J = node_pose.shape[0], node_pose.shape[1] if node_pose.dim() == 3 else PANOPTIC15.num_joints
    counts = torch.bincount(view_index, minlength=num_views)
    n = max(int(counts.max()) if M else 0, 1)
    slot = torch.arange(M) - (torch.cumsum(counts, 0) - counts)[view_index]
    scale = torch.tensor([Wc, Hc], dtype=torch.float64) / image_size.double()[view_index]  # (M, 2)
    xy = (node_pose[..., :2].double() + 0.5) * scale[:, None] - 0.5
    poses = torch.zeros(num_views, n, J, 3, dtype=torch.float32)
    poses[view_index, slot] = torch.cat([xy, node_pose[..., 2:].double()], -1).float()
    valid = torch.zeros(num_views, n, dtype=torch.bool)
    valid[view_index, slot] = True
    return render_heatmaps(poses, valid, (Wc, Hc), 1.0, cfg.canvas_sigma)


def collate(graphs: Sequence[FrameGraph], cfg: Stage1Config = Stage1Config()) -> Stage1Batch:
    """One flat hypergraph of B frames (edges padded to V_max views with dustbins)."""
    if not graphs:
        raise DisposeInputError("no frames to collate", field="graphs", fix="pass at least one frame")
    B = len(graphs)
    V_max = max(g.num_views for g in graphs)
    edges, glob, counts, batch, cues, offsets = [], [], [], [], [], [0]
    xy, score, pose, sizes, node_fview = [], [], [], [], []
    node_base, view_base = 0, 0
    for b, g in enumerate(graphs):
        pad = V_max - g.num_views
        e = torch.nn.functional.pad(g.edges.long(), (0, pad), value=DUSTBIN)
        n = torch.tensor(list(g.num_nodes) + [0] * pad, dtype=torch.long)
        first = torch.cumsum(n, 0) - n + node_base  # (V_max,) global id of each view's first node
        edges.append(e)
        glob.append(torch.where(e == DUSTBIN, e, e + first[None]))
        counts.append(n)
        batch.append(torch.full((e.shape[0],), b, dtype=torch.long))
        cues.append(g.cue.float())
        offsets.append(offsets[-1] + e.shape[0])
        node_fview.append(g.node_view + view_base)
        xy.append(g.node_xy)
        score.append(g.node_score)
        pose.append(g.node_pose)
        sizes.append(g.image_size)
        node_base += int(n.sum())
        view_base += g.num_views
    edges_t, glob_t = torch.cat(edges), torch.cat(glob)
    support = EdgeSupport.create(edges_t, torch.stack(counts), torch.cat(batch))
    node_batch = torch.repeat_interleave(torch.arange(B), torch.tensor([int(c.sum()) for c in counts]))
    layout = HypergraphLayout.build(glob_t, node_base, support.edge_batch, node_batch, B)
    fview = torch.cat(node_fview)
    all_xy, all_score, all_pose = torch.cat(xy), torch.cat(score), torch.cat(pose)
    image_size = torch.cat(sizes)
    per_view = torch.bincount(fview, minlength=view_base).tolist()
    inputs = node_inputs_from_detections(all_xy.split(per_view), all_score.split(per_view), all_pose.split(per_view),
                                         image_size, cfg.node_features.half_pixel)
    canvas = render_canvas(all_pose, fview, image_size, view_base, cfg.nodes)
    return Stage1Batch(support, layout, torch.cat(cues), inputs, canvas, tuple(offsets))
