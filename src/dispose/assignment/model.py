"""Stage I end to end: detections -> root hypergraph -> projected diffusion -> disjoint hyperedges.

Dimension legend: B frames in a batch, V views of a frame (V_max over the batch), N_v
nodes of view v, M nodes of a frame (or of the batch), E hyperedges, J = 15 joints,
d the model width.

Keypoint mode (no images): the nodes of view v are the mid-hips (Panoptic-15 joint
``root_joint`` = 2) of its 2D detections (:func:`candidates_from_detections`), at most
``max_nodes_per_view`` (the release's K = 10 slots; the lowest root scores are cut).
The hypergraph is built on the roots only (J = 1, :func:`build_hypergraph`, release
pruning; the Cartesian product is never enumerated). Node features
(:class:`NodeFeatureEncoder`, ``feature_source="heatmaps"``): deformable attention on a
small conv pyramid of heatmaps rendered from *all* joints of every detection of the view,
plus the candidate's score and its detection's root-relative 2D pose.

The canvas: each view is rendered on a fixed ``canvas_size`` grid that spans the whole
image (anisotropic when aspect ratios differ), so views of every rig and frame share one
tensor and one encoder call. Image px ``x`` maps to canvas px ``(x + 0.5) Wc / W - 0.5``,
whose ``grid_sample`` coordinate is ``(x + 0.5) / W``; the node features therefore use
``half_pixel=True`` (the release's ``x / W`` would sample half a canvas pixel up-left).

Inference (:meth:`Stage1Model.associate`): frames are prepared one by one
(:func:`prepare_frame`: candidates + hypergraph), collated into one flat edge list with
``edge_batch`` (:func:`collate`), node features are computed once, the
:class:`HypergraphLayout`, the denoiser's static cache (:meth:`HypergraphDenoiser.precompute`)
and the Sinkhorn plan are built once and reused by the 10 denoiser calls and the 22
projections of :func:`ddim_sample`, then every frame is decoded
greedily (:func:`decode_roots`). Everything runs under ``torch.inference_mode``; no
Python loop runs over edges or nodes (loops run over frames and views only).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import NamedTuple, Sequence

import torch
from torch import nn

from dispose.assignment.candidates import DetectionCandidates, candidates_from_detections
from dispose.assignment.decode import DecodeConfig, RootDecoding, decode_roots
from dispose.assignment.denoiser import DenoiserConfig, HypergraphLayout
from dispose.assignment.denoiser_split import make_denoiser
from dispose.assignment.diffusion import DiffusionConfig, cosine_alpha_bar, ddim_sample
from dispose.assignment.hypergraph import HypergraphConfig, build_hypergraph
from dispose.assignment.node_features import (NodeFeatureConfig, NodeFeatureEncoder, NodeInputs,
                                              node_inputs_from_detections, render_heatmaps)
from dispose.assignment.sinkhorn import EdgeSupport, SinkhornConfig
from dispose.assignment.types import DUSTBIN, Hypergraph
from dispose.data.frames import Frame
from dispose.data.skeletons import PANOPTIC15
from dispose.errors import DisposeInputError
from dispose.geometry import Cameras
from dispose.solvers.association import Association

METHOD_NAME = "dispose-stage1"


@dataclass(frozen=True)
class DetectionNodeConfig:
    """Root candidates from 2D detections and the keypoint canvas of the node features."""

    root_joint: int = PANOPTIC15.root  # release: root_idx 2 (mid-hip), configs/model/Backbone/ResNet.yaml
    min_score: float = 0.0  # a detection is a node when its root score is above this
    max_nodes_per_view: int = 10  # release: top-K = max_num_people = 10 slots per view
    canvas_size: tuple[int, int] = (64, 48)  # ours: (W, H) of the rendered keypoint canvas
    canvas_sigma: float = 1.0  # ours: Gaussian std of the rendered joints, canvas px


def _cpu_denoiser(width: int) -> DenoiserConfig:
    # ours: no global hyperedge self-attention (quadratic in E per frame; the paper has none)
    return DenoiserConfig(node_in_dim=width, d_model=width, global_edge_attention=False)


def _cpu_node_features(width: int) -> NodeFeatureConfig:
    return NodeFeatureConfig(d_model=width, n_heads=4, n_points=4, feature_source="heatmaps",
                             heatmap_widths=(16, 32, 64), heatmap_groups=8, half_pixel=True)


@dataclass(frozen=True)
class Stage1Config:
    """Everything Stage I needs (saved beside every checkpoint).

    The default is the CPU preset (width 96, 2 layers, 4 heads x 4 deformable points, no
    global hyperedge attention); the release uses width 192 x 2 layers with global attention
    (:meth:`release`), the paper 256 x 4 layers (:meth:`paper`).
    """

    nodes: DetectionNodeConfig = field(default_factory=DetectionNodeConfig)
    hypergraph: HypergraphConfig = field(default_factory=HypergraphConfig)
    node_features: NodeFeatureConfig = field(default_factory=lambda: _cpu_node_features(96))
    denoiser: DenoiserConfig = field(default_factory=lambda: _cpu_denoiser(96))
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)
    sinkhorn: SinkhornConfig = field(default_factory=SinkhornConfig)
    decode: DecodeConfig = field(default_factory=DecodeConfig)

    def __post_init__(self) -> None:
        if self.denoiser.node_in_dim != self.node_features.d_model:
            raise DisposeInputError(f"denoiser.node_in_dim={self.denoiser.node_in_dim} but node_features.d_model="
                                    f"{self.node_features.d_model}", field="denoiser.node_in_dim",
                                    fix="make them equal")
        if self.nodes.max_nodes_per_view > self.sinkhorn.capacity:
            raise DisposeInputError(f"max_nodes_per_view={self.nodes.max_nodes_per_view} exceeds the Sinkhorn "
                                    f"capacity {self.sinkhorn.capacity}", field="nodes.max_nodes_per_view",
                                    fix="raise sinkhorn.capacity or lower max_nodes_per_view")
        if self.node_features.feature_source == "backbone":
            raise DisposeInputError("image-backbone node features are not available in keypoint mode",
                                    field="node_features.feature_source", fix="use 'heatmaps' or 'none'")

    @classmethod
    def cpu(cls, width: int = 96) -> "Stage1Config":
        """The CPU preset (ours): width ``width``, 2 layers; the shipped checkpoint uses 96."""
        return cls(node_features=_cpu_node_features(width), denoiser=_cpu_denoiser(width))

    @classmethod
    def fast(cls, width: int = 32) -> "Stage1Config":
        """Ours, for CPU latency: width-``width`` node features and ``DenoiserConfig.fast(width, width)``
        (FFN ratio 2, separable cacheable cue conditioning), with the CPU run's hypergraph pruning
        (32 px RMS, "scaled" pre-filter). Diffusion (10 DDIM steps), Sinkhorn and decoding stay the
        release's. Reproduced by ``configs/stage1_fast.yaml`` (docs/stage1.md, "Fast preset")."""
        # ours: COMPOSE's Shelf/Panoptic threshold, as the shipped CPU run (training/stage1.py)
        graph = HypergraphConfig(pixel_threshold=1024.0, pairwise_mode="scaled")
        return cls(hypergraph=graph, node_features=_cpu_node_features(width),
                   denoiser=DenoiserConfig.fast(node_in_dim=width, d_model=width))

    @classmethod
    def split(cls, width: int = 96, step_width: int = 32, step_layers: int = 2) -> "Stage1Config":
        """Ours, for CPU latency: the CPU preset's node features and a static-trunk denoiser
        (``DenoiserConfig.split``: 2 trunk layers of width ``width`` once per frame, ``step_layers``
        layers of width ``step_width`` per DDIM step), with the CPU run's hypergraph pruning. Reproduced by
        ``configs/stage1_split.yaml`` (docs/stage1.md)."""
        graph = HypergraphConfig(pixel_threshold=1024.0, pairwise_mode="scaled")
        return cls(hypergraph=graph, node_features=_cpu_node_features(width),
                   denoiser=DenoiserConfig.split(node_in_dim=width, d_model=width, step_layers=step_layers,
                                                 step_d_model=step_width))

    @classmethod
    def release(cls) -> "Stage1Config":
        """The release's sizes: width 192, 2 layers, 8 heads x 8 points in the node attention."""
        nf = NodeFeatureConfig(d_model=192, feature_source="heatmaps", half_pixel=True)
        return cls(node_features=nf, denoiser=DenoiserConfig())

    @classmethod
    def paper(cls) -> "Stage1Config":
        """The paper's denoiser: h_d = 256, 4 layers, no noise gate, no global attention."""
        nf = NodeFeatureConfig(d_model=256, feature_source="heatmaps", half_pixel=True)
        return cls(node_features=nf, denoiser=DenoiserConfig.paper(node_in_dim=256))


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
    """Keep at most ``k`` candidates per view (highest root scores), in detection order."""
    parts = []
    for xy, s, p, i in zip(c.xy, c.score, c.pose, c.index):
        keep = torch.sort(torch.topk(s, k).indices).values if s.shape[0] > k else torch.arange(s.shape[0])
        parts.append((xy[keep], s[keep], p[keep], i[keep]))
    return DetectionCandidates(*(tuple(x) for x in zip(*parts))) if parts else c


def prepare_frame(frame: Frame, cfg: Stage1Config = Stage1Config()) -> PreparedFrame:
    """Candidates (detection mid-hips) and the pruned root hypergraph of one frame."""
    cams = frame.cameras
    if len(frame.views) != cams.num_views:
        raise DisposeInputError(f"frame {frame.index} has {len(frame.views)} views but {cams.num_views} cameras",
                                field="Frame.views", fix="give one ViewDetections per camera")
    cand = candidates_from_detections(frame.views, cfg.nodes.root_joint, cfg.nodes.min_score)
    cand = _top_candidates(cand, cfg.nodes.max_nodes_per_view)
    hg = build_hypergraph(cams, [xy[:, None] for xy in cand.xy], [s[:, None] for s in cand.score], cfg.hypergraph)
    J = cand.pose[0].shape[1] if cand.pose else PANOPTIC15.num_joints
    pose = torch.cat(cand.pose) if cand.pose else torch.zeros(0, J, 3, dtype=torch.float64)
    graph = FrameGraph(edges=hg.edges, cue=hg.cue.double(), num_nodes=hg.num_nodes,
                       node_xy=hg.node_uv[:, 0].double(), node_score=hg.node_score[:, 0].double(),
                       node_pose=pose.double(), node_view=hg.node_view,
                       image_size=cams.image_size.detach().double().cpu())
    return PreparedFrame(graph, hg, cams, cand.index)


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


class Stage1Timing:
    """Accumulated wall-clock seconds of :meth:`Stage1Model.associate` (``frames`` counted)."""

    PARTS = ("graph", "node_features", "denoiser", "sinkhorn", "decode")

    def __init__(self) -> None:
        self.seconds = {k: 0.0 for k in self.PARTS}
        self.frames = 0

    def ms_per_frame(self) -> dict[str, float]:
        out = {k: 1000.0 * v / max(self.frames, 1) for k, v in self.seconds.items()}
        out["total"] = sum(out.values())
        return out


class Stage1Output(NamedTuple):
    """Stage I result of one frame: the decoded roots (node indices), the same people as an
    :class:`Association` over the views' *detection* indices, and the sampled masses x0 (E,)."""

    decoding: RootDecoding
    association: Association
    x0: torch.Tensor


def nodes_to_detections(edges: torch.Tensor, det_index: Sequence[torch.Tensor]) -> torch.Tensor:
    """(P, V) node indices within each view -> detection rows (DUSTBIN kept)."""
    V = edges.shape[1]
    n = max([int(d.shape[0]) for d in det_index] + [1])
    table = torch.full((V, n + 1), DUSTBIN, dtype=torch.long)  # column n = the dustbin
    for v, d in enumerate(det_index):
        table[v, : d.shape[0]] = d.long()
    idx = torch.where(edges == DUSTBIN, torch.full_like(edges, n), edges)
    return table[torch.arange(V)[None, :], idx]


class Stage1Model(nn.Module):
    """Node encoder + hypergraph denoiser; sampling and decoding around them (see module doc)."""

    def __init__(self, cfg: Stage1Config = Stage1Config()):
        super().__init__()
        self.cfg = cfg
        self.node_encoder = NodeFeatureEncoder(cfg.node_features)
        self.denoiser = make_denoiser(cfg.denoiser)
        d = cfg.diffusion
        self.register_buffer("alpha_bar", cosine_alpha_bar(d.num_train_steps, d.schedule_s, d.alpha_bar_min).float(),
                             persistent=False)

    def encode_nodes(self, batch: Stage1Batch) -> torch.Tensor:
        """(M, d) node features of the batch (global node order)."""
        return self.node_encoder(batch.node_inputs, heatmaps=batch.canvas)

    def denoise(self, node_feat: torch.Tensor, batch: Stage1Batch, x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """Raw u0_hat (E,) from node features (M, d), masses x_t (E,) and timesteps t (B,) long."""
        t = t.reshape(-1).expand(batch.num_frames) if t.numel() == 1 else t
        return self.denoiser(node_feat, batch.layout, x_t.float(), batch.cue, t, alpha_bar_t=self.alpha_bar[t])

    def forward(self, batch: Stage1Batch, x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """Training call: raw u0_hat (E,) for masses x_t (E,) at timesteps t (B,)."""
        return self.denoise(self.encode_nodes(batch), batch, x_t, t)

    @torch.inference_mode()
    def sample(self, batch: Stage1Batch, timing: Stage1Timing | None = None) -> torch.Tensor:
        """Projected DDIM sampling of the batch; returns x0 (E,) float64."""
        if batch.support.num_edges == 0:
            return torch.zeros(0, dtype=torch.float64)
        t0 = time.perf_counter()
        feat = self.encode_nodes(batch)
        t1 = time.perf_counter()
        cache = self.denoiser.precompute(feat, batch.layout, batch.cue)  # (x_t, t)-independent part, once
        spent = [time.perf_counter() - t1]

        def denoise_fn(x_t: torch.Tensor, t: int) -> torch.Tensor:
            s = time.perf_counter()
            tt = torch.full((batch.num_frames,), int(t), dtype=torch.long)
            out = self.denoiser(None, None, x_t.float(), None, tt, alpha_bar_t=self.alpha_bar[tt], cache=cache)
            spent[0] += time.perf_counter() - s
            return out

        x0 = ddim_sample(denoise_fn, batch.support, self.cfg.diffusion, sinkhorn_cfg=self.cfg.sinkhorn).x0
        if timing is not None:
            total = time.perf_counter() - t1
            timing.seconds["node_features"] += t1 - t0
            timing.seconds["denoiser"] += spent[0]
            timing.seconds["sinkhorn"] += total - spent[0]
        return x0

    @torch.inference_mode()
    def associate_prepared(self, frames: Sequence[PreparedFrame], timing: Stage1Timing | None = None
                           ) -> list[Stage1Output]:
        """Stage I on prepared frames, all in one batch."""
        if not frames:
            return []
        was_training = self.training
        self.eval()
        try:
            t0 = time.perf_counter()
            batch = collate([f.graph for f in frames], self.cfg)
            if timing is not None:
                timing.seconds["graph"] += time.perf_counter() - t0
            x0 = self.sample(batch, timing)
            t1 = time.perf_counter()
            out = []
            for b, f in enumerate(frames):
                x0_b = x0[batch.edge_offsets[b]: batch.edge_offsets[b + 1]]
                dec = decode_roots(f.hypergraph, x0_b, f.cameras, self.cfg.decode)
                det = nodes_to_detections(dec.edges, f.det_index)
                assoc = Association(edges=det, scores=dec.scores.double(), method=METHOD_NAME)
                out.append(Stage1Output(dec, assoc, x0_b))
            if timing is not None:
                timing.seconds["decode"] += time.perf_counter() - t1
                timing.frames += len(frames)
            return out
        finally:
            self.train(was_training)

    def associate(self, frames: Sequence[Frame], batch_size: int = 32,
                  timing: Stage1Timing | None = None) -> list[Stage1Output]:
        """Stage I on frames, ``batch_size`` frames per denoising batch.

        Returns one :class:`Stage1Output` per frame: ``decoding`` (node indices, triangulated
        roots (P, 3) mm, scores) and ``association`` (P, V) over the views' detection rows.
        """
        out: list[Stage1Output] = []
        for s in range(0, len(frames), max(int(batch_size), 1)):
            t0 = time.perf_counter()
            prepared = [prepare_frame(f, self.cfg) for f in frames[s: s + batch_size]]
            if timing is not None:
                timing.seconds["graph"] += time.perf_counter() - t0
            out += self.associate_prepared(prepared, timing)
        return out
