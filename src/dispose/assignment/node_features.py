"""Node features of the Stage I hypergraph, sampled at the 2D root candidates.

Dimension legend: V views (or flattened batch x views; every op is per view),
N candidate slots per view (padded), M = number of valid candidates, C channels,
L feature levels, J joints, d the model width.

Sampling points are normalised ``[0, 1]`` image/feature-map coordinates and
follow :func:`torch.nn.functional.grid_sample` with ``align_corners=False``:
``u = 0`` is the left border of the map and pixel ``i`` has its centre at
``(i + 0.5) / W``. :func:`pixels_to_norm` converts pixels either that way
(``half_pixel=True``) or as the release does, ``x / W`` (which samples half a pixel
up-left of the candidate; ``half_pixel=False``, the default of
:class:`NodeFeatureConfig`).

A node's feature (release facts 1.4) is the output of a multi-scale deformable
attention (:class:`ProjectiveDeformableAttention`, Deformable-DETR style, pure
PyTorch) on backbone features. Without images, the maps are instead encoded from
heatmaps rendered from all detections (:func:`dispose.data.heatmaps.render_heatmaps`,
:class:`HeatmapEncoder`). Two optional terms are ours, not the release's: an
embedding of the candidate's confidence and an MLP on its detection's
root-relative 2D pose.

Cost: the (affine) input and value projections commute with bilinear sampling, so
they are applied to the samples, never to whole maps: ``O(V N heads L points C)`` for
sampling plus ``O(V N L heads C d_head)`` for projecting, independent of map size.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, NamedTuple, Sequence

import torch
import torch.nn.functional as F
from torch import nn

from dispose.assignment.candidates import RootCandidates
from dispose.assignment.point_sampling import (
    PointMaps,
    prepare_point_maps,
    sample_points,
)
from dispose.checks import check_choice, check_shape
from dispose.errors import DisposeInputError

FEATURE_SOURCES = ("backbone", "heatmaps", "none")


def pixels_to_norm(xy_px: torch.Tensor, size_wh: torch.Tensor, half_pixel: bool) -> torch.Tensor:
    """Pixels (..., 2) -> normalised (..., 2) for ``grid_sample(align_corners=False)``.

    Args:
        xy_px: (..., 2) pixel coordinates (origin at the centre of the top-left pixel).
        size_wh: (..., 2) or (2,) map/image size (W, H), broadcastable to ``xy_px``.
        half_pixel: True gives ``(x + 0.5) / W`` (pixel centres exact); False ``x / W`` (release).
    """
    size = size_wh.to(xy_px.dtype)
    return (xy_px + 0.5) / size if half_pixel else xy_px / size


def _grid_sample_points(fmap: torch.Tensor, points_norm: torch.Tensor) -> torch.Tensor:
    """(B, C, H, W) map, (B, M, P, 2) points in [0, 1] -> (B, C, M, P) bilinear samples (zero padding)."""
    grid = points_norm.to(fmap.dtype) * 2.0 - 1.0
    return F.grid_sample(fmap, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


def sample_features(feature_maps: Sequence[torch.Tensor], points_norm: torch.Tensor) -> torch.Tensor:
    """Bilinear features at points, concatenated over levels.

    Args:
        feature_maps: L maps (V, C_l, H_l, W_l).
        points_norm: (V, M, 2) normalised (x, y) in [0, 1] (see module docstring).

    Returns:
        (V, M, sum_l C_l); points outside the map read zeros.

    >>> fmap = torch.arange(12.0).reshape(1, 1, 3, 4)
    >>> sample_features([fmap], torch.tensor([[[(2 + 0.5) / 4, (1 + 0.5) / 3]]])).item()
    6.0
    """
    dims: dict[str, int] = {}
    check_shape(points_norm, "V M 2", dims, "points_norm")
    out = []
    for lvl, fmap in enumerate(feature_maps):
        check_shape(fmap, "V C H W", {"V": dims["V"]}, f"feature_maps[{lvl}]")
        out.append(_grid_sample_points(fmap, points_norm[:, :, None])[..., 0].transpose(1, 2))
    return torch.cat(out, dim=-1)


class ProjectiveDeformableAttention(nn.Module):
    """Multi-scale deformable attention at 2D reference points (pure PyTorch).

    Per level, the map (projected to ``d_model`` by a 1x1 conv when its channels
    differ) is sampled at the reference point; that sample (plus an optional query)
    is the level's query. Shared linears predict, per level, ``n_heads x n_points``
    offsets (level pixels, divided by the level's (W, H)) and attention logits; a
    softmax runs over ``levels x points`` per head; value-projected features are
    sampled at the offset points, weighted, summed and output-projected.
    Initialisation as Deformable-DETR (release facts 1.4).
    """

    def __init__(self, d_model: int, n_levels: int, n_heads: int = 8, n_points: int = 8,
                 in_channels: Sequence[int] | None = None):
        super().__init__()
        if d_model % n_heads:
            raise DisposeInputError(f"d_model={d_model} is not divisible by n_heads={n_heads}",
                                    field="n_heads", fix="choose n_heads dividing d_model")
        in_channels = tuple(in_channels) if in_channels is not None else (d_model,) * n_levels
        if len(in_channels) != n_levels:
            raise DisposeInputError(f"{len(in_channels)} in_channels for {n_levels} levels", field="in_channels",
                                    fix="give one channel count per level")
        self.d_model, self.n_levels, self.n_heads, self.n_points = d_model, n_levels, n_heads, n_points
        self.input_proj = nn.ModuleList(
            nn.Identity() if c == d_model else nn.Conv2d(c, d_model, kernel_size=1) for c in in_channels)
        self.sampling_offsets = nn.Linear(d_model, n_heads * n_points * 2)
        self.attention_weights = nn.Linear(d_model, n_heads * n_points)
        self.value_proj = nn.Linear(d_model, d_model)
        self.output_proj = nn.Linear(d_model, d_model)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        nn.init.zeros_(self.sampling_offsets.weight)
        theta = torch.arange(self.n_heads, dtype=torch.float32) * (2.0 * math.pi / self.n_heads)
        grid = torch.stack([theta.cos(), theta.sin()], -1)
        grid = grid / grid.abs().amax(-1, keepdim=True)  # unit direction per head, max |coord| = 1
        grid = grid[:, None, :] * torch.arange(1, self.n_points + 1, dtype=torch.float32)[None, :, None]
        with torch.no_grad():
            self.sampling_offsets.bias.copy_(grid.reshape(-1))
        nn.init.zeros_(self.attention_weights.weight)
        nn.init.zeros_(self.attention_weights.bias)
        for lin in (self.value_proj, self.output_proj):
            nn.init.xavier_uniform_(lin.weight)
            nn.init.zeros_(lin.bias)

    def forward(self, feature_maps: Sequence[torch.Tensor], points_norm: torch.Tensor,
                query: torch.Tensor | None = None) -> torch.Tensor:
        """Attend around ``points_norm``.

        Args:
            feature_maps: L maps (V, C_l, H_l, W_l).
            points_norm: (V, M, 2) reference points in [0, 1].
            query: optional (V, M, d) added to every level's sampled query.

        Returns:
            (V, M, d).
        """
        if len(feature_maps) != self.n_levels:
            raise DisposeInputError(f"got {len(feature_maps)} feature levels, module has {self.n_levels}",
                                    field="feature_maps", fix="pass one map per level")
        return self.forward_prepared([prepare_point_maps(f) for f in feature_maps], points_norm, query)

    def forward_prepared(self, maps: Sequence[PointMaps], points_norm: torch.Tensor,
                         query: torch.Tensor | None = None) -> torch.Tensor:
        """:meth:`forward` on maps laid out once by :func:`prepare_point_maps` (reuse them across calls).

        The maps carry a ones channel: its samples are the sums of the bilinear weights, so the
        affine projections apply to samples instead of to whole maps (exact). Shapes as :meth:`forward`
        (N = V, or B*V images).
        """
        N, M, _ = points_norm.shape
        nh, npt, L = self.n_heads, self.n_points, self.n_levels
        dh = self.d_model // nh
        if query is not None:
            check_shape(query, "N M D", {"N": N, "M": M, "D": self.d_model}, "query")
        affine = [self._level_affine(lvl) for lvl in range(L)]
        ones = points_norm.new_ones(N, M, 1)
        q = torch.stack([sample_points(m, points_norm[:, :, None], ones) @ a_in.t()
                         for m, (a_in, _) in zip(maps, affine)], 2)  # (N, M, L, d)
        if query is not None:
            q = q + query[:, :, None]
        off = self.sampling_offsets(q).view(N, M, L, nh, npt, 2)
        logits = self.attention_weights(q).view(N, M, L, nh, npt)
        attn = logits.permute(0, 1, 3, 2, 4).reshape(N, M, nh, L * npt).softmax(-1).view(N, M, nh, L, npt)
        out = q.new_zeros(N, M, nh, dh)
        for lvl, (m, (_, a_val)) in enumerate(zip(maps, affine)):
            norm = torch.tensor([m.width, m.height], dtype=off.dtype, device=off.device)
            loc = points_norm[:, :, None, None] + off[:, :, lvl] / norm  # (N, M, nh, npt, 2)
            pooled = sample_points(m, loc.reshape(N, M * nh, npt, 2), attn[:, :, :, lvl].reshape(N, M * nh, npt))
            out = out + torch.einsum("nmhc,hdc->nmhd", pooled.view(N, M, nh, -1), a_val.view(nh, dh, -1))
        return self.output_proj(out.reshape(N, M, self.d_model))

    def _level_affine(self, lvl: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Level l's input projection and value projection as (d, C_l + 1) matrices ``[W | b]``."""
        proj, d = self.input_proj[lvl], self.d_model
        if isinstance(proj, nn.Identity):
            w = self.value_proj.weight
            a_in = torch.cat([torch.eye(d, dtype=w.dtype, device=w.device), w.new_zeros(d, 1)], 1)
        else:
            a_in = torch.cat([proj.weight.view(d, -1), proj.bias[:, None]], 1)
        a_val = self.value_proj.weight @ a_in
        a_val = torch.cat([a_val[:, :-1], a_val[:, -1:] + self.value_proj.bias[:, None]], 1)
        return a_in, a_val


class HeatmapEncoder(nn.Module):
    """A small conv pyramid on (V, J, H, W) heatmaps: level l has stride 2^(l+1) w.r.t. the input."""

    def __init__(self, in_channels: int, widths: Sequence[int], groups: int):
        super().__init__()
        layers, c = [], in_channels
        for w in widths:
            layers.append(nn.Sequential(nn.Conv2d(c, w, 3, stride=2, padding=1), nn.GroupNorm(groups, w), nn.SiLU()))
            c = w
        self.levels = nn.ModuleList(layers)

    def forward(self, heatmaps: torch.Tensor) -> list[torch.Tensor]:
        out, x = [], heatmaps
        for layer in self.levels:
            x = layer(x)
            out.append(x)
        return out


@dataclass(frozen=True)
class NodeFeatureConfig:
    """Node feature encoder settings (see module docstring)."""

    # read by nothing (the rendered canvas is assignment.inputs'); checkpoints before 2026-12-25 hold them
    RETIRED_KEYS: ClassVar[tuple[str, ...]] = ("render_stride", "render_sigma")

    d_model: int = 192  # release: configs/model/Assignment/HGDiffusion.yaml (ProjAttn d_model)
    n_heads: int = 8  # release: ProjAttn heads
    n_points: int = 8  # release: ProjAttn points per head and level
    feature_source: str = "heatmaps"  # "backbone" (release), "heatmaps" (ours, detections only), "none"
    backbone_channels: tuple[int, ...] = (256, 256, 256)  # release: deconv-3/2/1 outputs, strides 4/8/16
    num_joints: int = 15  # Panoptic-15 heatmap channels
    heatmap_widths: tuple[int, ...] = (16, 32, 64)  # ours: HeatmapEncoder levels
    heatmap_groups: int = 8  # ours: GroupNorm groups
    half_pixel: bool = False  # release: points = x / W; True: (x + 0.5) / W
    use_score: bool = True  # ours: embed the candidate's confidence
    use_pose: bool = True  # ours: MLP on the detection's root-relative 2D pose
    pose_gain: float = 4.0  # ours: root-relative offsets are divided by max(W, H) / pose_gain

    def __post_init__(self):
        check_choice(self.feature_source, FEATURE_SOURCES, "feature_source")


class NodeInputs(NamedTuple):
    """Candidates of one frame, padded to N slots per view.

    Attributes:
        points_norm: (V, N, 2) candidate positions, normalised [0, 1] (see :func:`pixels_to_norm`).
        valid: (V, N) bool; valid slots are the nodes, in view-major order.
        score: (V, N) candidate confidence.
        root_xy: optional (V, N, 2) candidate px (needed with ``pose``).
        pose: optional (V, N, J, 3) detection pose px + score.
        pose_valid: optional (V, N) bool, the slot has a detection pose.
        image_size: optional (V, 2) image (W, H) px (needed with ``pose``).
    """

    points_norm: torch.Tensor
    valid: torch.Tensor
    score: torch.Tensor
    root_xy: torch.Tensor | None = None
    pose: torch.Tensor | None = None
    pose_valid: torch.Tensor | None = None
    image_size: torch.Tensor | None = None


def node_inputs_from_detections(xy: Sequence[torch.Tensor], score: Sequence[torch.Tensor],
                                pose: Sequence[torch.Tensor], image_size: torch.Tensor,
                                half_pixel: bool = False) -> NodeInputs:
    """Pad per-view detection candidates (e.g. :class:`~dispose.assignment.candidates.DetectionCandidates`).

    Args:
        xy: V tensors (N_v, 2) px; score: V tensors (N_v,); pose: V tensors (N_v, J, 3).
        image_size: (V, 2) image (W, H) px.
        half_pixel: normalisation convention of :func:`pixels_to_norm`.
    """
    V = len(xy)
    check_shape(image_size, "V 2", {"V": V}, "image_size")
    n = max([int(s.shape[0]) for s in score] + [1])
    J = int(pose[0].shape[1]) if V else 0
    dtype = torch.float32
    P = torch.zeros(V, n, 2, dtype=dtype)
    S = torch.zeros(V, n, dtype=dtype)
    Q = torch.zeros(V, n, J, 3, dtype=dtype)
    valid = torch.zeros(V, n, dtype=torch.bool)
    for v in range(V):  # per view (V <= 31), not per node
        k = int(score[v].shape[0])
        P[v, :k], S[v, :k], Q[v, :k], valid[v, :k] = xy[v], score[v], pose[v], True
    size = image_size.to(dtype)
    pts = pixels_to_norm(P, size[:, None, :], half_pixel)
    return NodeInputs(pts, valid, S, P, Q, valid.clone(), size)


def node_inputs_from_peaks(peaks: RootCandidates, half_pixel: bool = False) -> NodeInputs:
    """Heatmap peaks -> :class:`NodeInputs` (no poses); points normalised by the heatmap size."""
    size = torch.tensor(peaks.heatmap_size, dtype=peaks.xy_heatmap.dtype)
    pts = pixels_to_norm(peaks.xy_heatmap, size, half_pixel)
    return NodeInputs(pts.float(), peaks.valid, peaks.score.float(), peaks.xy_image.float())


class NodeFeatureEncoder(nn.Module):
    """Node features (M, d) from sampled map features, candidate score and detection pose."""

    def __init__(self, cfg: NodeFeatureConfig = NodeFeatureConfig()):
        super().__init__()
        self.cfg = cfg
        d = cfg.d_model
        self.heatmap_encoder = None
        self.attention = None
        if cfg.feature_source == "heatmaps":
            self.heatmap_encoder = HeatmapEncoder(cfg.num_joints, cfg.heatmap_widths, cfg.heatmap_groups)
            chans = cfg.heatmap_widths
        else:
            chans = cfg.backbone_channels
        if cfg.feature_source != "none":
            self.attention = ProjectiveDeformableAttention(d, len(chans), cfg.n_heads, cfg.n_points, chans)
        self.score_embed = (nn.Sequential(nn.Linear(1, d), nn.SiLU(), nn.Linear(d, d)) if cfg.use_score else None)
        self.pose_mlp = (nn.Sequential(nn.Linear(3 * cfg.num_joints + 1, d), nn.SiLU(), nn.Linear(d, d))
                         if cfg.use_pose else None)

    def pose_features(self, inputs: NodeInputs) -> torch.Tensor:
        """(V, N, 3J + 1): root-relative xy * pose_gain / max(W, H), scores, has-pose flag."""
        if inputs.pose is None or inputs.root_xy is None or inputs.image_size is None:
            raise DisposeInputError("use_pose needs pose, root_xy and image_size", field="NodeInputs.pose",
                                    fix="build inputs with node_inputs_from_detections or set use_pose=False")
        pose = inputs.pose.to(inputs.points_norm.dtype)
        V, N, J, _ = pose.shape
        has = inputs.pose_valid if inputs.pose_valid is not None else inputs.valid
        has = (has & inputs.valid).to(pose.dtype)  # (V, N)
        scale = inputs.image_size.to(pose.dtype).amax(-1)[:, None, None, None] / self.cfg.pose_gain
        rel = (pose[..., :2] - inputs.root_xy.to(pose.dtype)[:, :, None]) / scale
        present = (pose[..., 2:] > 0).to(pose.dtype) * has[..., None, None]
        feat = torch.cat([rel * present, pose[..., 2:] * present], -1).reshape(V, N, 3 * J)
        return torch.cat([feat, has[..., None]], -1)

    def forward(self, inputs: NodeInputs, feature_maps: Sequence[torch.Tensor] | None = None,
                heatmaps: torch.Tensor | None = None) -> torch.Tensor:
        """Node features of the valid slots, view-major.

        Args:
            inputs: :class:`NodeInputs` (V, N) padded candidates.
            feature_maps: L backbone maps (V, C_l, H_l, W_l) (``feature_source="backbone"``).
            heatmaps: (V, J, H, W) heatmaps (``feature_source="heatmaps"``), e.g. from
                :func:`dispose.data.heatmaps.render_heatmaps` or the backbone's heatmap head.

        Returns:
            (M, d), M = ``inputs.valid.sum()``; row order = ``inputs.valid.nonzero()``.
        """
        dims: dict[str, int] = {}
        check_shape(inputs.points_norm, "V N 2", dims, "points_norm")
        check_shape(inputs.valid, "V N", dims, "valid")
        check_shape(inputs.score, "V N", dims, "score")
        V, N = dims["V"], dims["N"]
        dtype = inputs.points_norm.dtype
        h = inputs.points_norm.new_zeros(V, N, self.cfg.d_model)
        if self.cfg.feature_source == "heatmaps":
            if heatmaps is None:
                raise DisposeInputError("feature_source='heatmaps' needs heatmaps", field="heatmaps",
                                        fix="render them with render_heatmaps(...)")
            check_shape(heatmaps, "V J H W", {"V": V, "J": self.cfg.num_joints}, "heatmaps")
            feature_maps = self.heatmap_encoder(heatmaps.to(dtype))
        elif self.cfg.feature_source == "backbone" and feature_maps is None:
            raise DisposeInputError("feature_source='backbone' needs feature_maps", field="feature_maps",
                                    fix="pass the backbone's deconv feature levels")
        if self.attention is not None:
            h = h + self.attention(feature_maps, inputs.points_norm)
        if self.score_embed is not None:
            h = h + self.score_embed(inputs.score.to(dtype)[..., None])
        if self.pose_mlp is not None:
            h = h + self.pose_mlp(self.pose_features(inputs))
        return h[inputs.valid]
