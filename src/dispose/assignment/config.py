"""Stage I configuration: :class:`Stage1Config` (everything Stage I needs, saved beside every
checkpoint) and its presets; :class:`DetectionNodeConfig` (root candidates from detections)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from dispose.assignment.candidates import HIP_SHOULDER_RATIO
from dispose.assignment.decode import DecodeConfig
from dispose.assignment.denoiser import DenoiserConfig
from dispose.assignment.diffusion import DiffusionConfig
from dispose.assignment.hypergraph import HypergraphConfig
from dispose.assignment.node_features import NodeFeatureConfig
from dispose.assignment.sinkhorn import SinkhornConfig
from dispose.checks import check_equal_fields
from dispose.data.skeletons import PANOPTIC15
from dispose.errors import DisposeInputError


@dataclass(frozen=True)
class DetectionNodeConfig:
    """Root candidates from 2D detections and the keypoint canvas of the node features."""

    root_joint: int = PANOPTIC15.root  # release: root_idx 2 (mid-hip), configs/model/Backbone/ResNet.yaml
    min_score: float = 0.0  # a detection is a node when its root score is above this
    # ours: a detection without the root and with one hip becomes a node at the hips' estimated
    # midpoint (candidates.detection_roots); False = the release (such a person is no node in that view)
    single_hip_fallback: bool = True
    hip_shoulder_ratio: float = HIP_SHOULDER_RATIO  # ours: measured, see assignment.candidates
    max_nodes_per_view: int = 10  # release: top-K = max_num_people = 10 slots per view
    canvas_size: tuple[int, int] = (64, 48)  # ours: (W, H) of the rendered keypoint canvas
    canvas_sigma: float = 1.0  # ours: Gaussian std of the rendered joints, canvas px


def cpu_hypergraph() -> HypergraphConfig:
    """The pruning of the shipped CPU run and its presets. Ours: COMPOSE's Panoptic/Shelf threshold
    (32 px RMS) keeps the support ~3x smaller than the release's 64 px on 1080p synthetic views; the
    "scaled" pre-filter gives the same support, faster. The metric test (``HypergraphConfig.metric_threshold``)
    came after the shipped run, which ``metric_threshold=math.inf`` reproduces."""
    return HypergraphConfig(pixel_threshold=1024.0, pairwise_mode="scaled")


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
        check_equal_fields("denoiser.node_in_dim", self.denoiser.node_in_dim, "node_features.d_model",
                           self.node_features.d_model, "make them equal")
        check_equal_fields("denoiser.output_clip", self.denoiser.output_clip, "diffusion.clip", self.diffusion.clip,
                           "make them equal (release: 30)")
        if self.sinkhorn.marginals == "capacity" and not math.isclose(self.denoiser.uniform_mass,
                                                                      1.0 / self.sinkhorn.capacity):
            raise DisposeInputError(f"denoiser.uniform_mass={self.denoiser.uniform_mass} is not 1 / sinkhorn.capacity "
                                    f"({self.sinkhorn.capacity})", field="denoiser.uniform_mass",
                                    fix=f"set it to {1.0 / self.sinkhorn.capacity:g} (the capacity marginal's mass)")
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
        return cls(hypergraph=cpu_hypergraph(), node_features=_cpu_node_features(width),
                   denoiser=DenoiserConfig.fast(node_in_dim=width, d_model=width))

    @classmethod
    def split(cls, width: int = 96, step_width: int = 32, step_layers: int = 2) -> "Stage1Config":
        """Ours, for CPU latency: the CPU preset's node features and a static-trunk denoiser
        (``DenoiserConfig.split``: 2 trunk layers of width ``width`` once per frame, ``step_layers``
        layers of width ``step_width`` per DDIM step), with the CPU run's hypergraph pruning. Reproduced by
        ``configs/stage1_split.yaml`` (docs/stage1.md)."""
        return cls(hypergraph=cpu_hypergraph(), node_features=_cpu_node_features(width),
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
