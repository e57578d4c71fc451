"""Stage II hypergraph pose decoder (paper Sec. 3.2 and App. B; release: graph_decoder.py).

Dimension legend: V views, P person slots, J joints (Panoptic-15), d = d_model,
L feature levels. World mm, z up; pixels of the (possibly augmented) images the
cameras describe.

Each of the T layers maps poses (P, J, 3) to refined poses:

1. project every joint into every view (full distortion); a node (v, p, j) is valid
   when it is in front of the camera, inside the image and its person slot is valid;
2. projective deformable attention at the normalised projections, plus position
   (xyz in the space box), joint-type and camera-ray embeddings;
3. stage-1 multi-view hypergraph convolution (intra-view person + inter-view joint edges);
4. per node: 2D offset ``tanh(.) * offset_scale * max(W, H)`` px and a confidence logit;
   triangulation weights = softmax of the logits over valid views;
5. weighted DLT triangulation of the refined 2D points
   (:func:`dispose.geometry.triangulate`, with its residual); joints with fewer
   than two valid views keep their previous position;
6. view aggregation (attention logits + 0.5 log weight) to per-joint features;
7. stage-2 person-part hypergraph convolution;
8. geometric feedback and FFN update the content queries.

No parameter depends on V or P (P <= ``max_instances``). The input 3D of every layer
is detached (release); every layer's output is returned for deep supervision.

Batches of frames (:meth:`HypergraphPoseDecoder.forward_batch`): B frames seen by the same V
cameras, each with P slots, are decoded at once. Their people are concatenated along the
person dimension (frame-major, B*P slots) for every per-node step; only the deformable
sampling reads frame b's maps (B*V maps, frame-major), and each slot keeps its instance
query ``p``. Every hyperedge joins the nodes of one person, so frames never share one, and
invalid (padding) slots are isolated: frame b's poses are those of decoding it alone.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import NamedTuple, Sequence

import torch
from torch import nn

from dispose.assignment.node_features import (
    ProjectiveDeformableAttention,
    pixels_to_norm,
)
from dispose.assignment.point_sampling import PointMaps, prepare_point_maps
from dispose.checks import check_choice, check_shape
from dispose.errors import DisposeInputError
from dispose.geometry import Cameras, triangulate
from dispose.geometry.cameras import MIN_DEPTH_MM, world_to_camera
from dispose.regression.anchors import (
    ANCHOR_MODES,
    AnchorConfig,
    AnchorEmbedding,
    anchor_box_size,
    anchor_features,
    anchor_prior_logit,
)
from dispose.regression.blocks import (
    FeedForward,
    GeometricFeedback,
    HypergraphBlock,
    OffsetHead,
    RayEmbedding,
    masked_softmax,
)
from dispose.regression.encoder import FeatureMaps
from dispose.regression.hypergraphs import (
    KIND_JOINT,
    KIND_PART,
    KIND_PERSON,
    PANOPTIC15_PART_GROUPS,
    multiview_incidence,
    person_part_incidence,
)
from dispose.regression.prior import place_prior

RELEASE_HG_MODES = (("node", "node"), ("edge", "edge"), ("node", "node"), ("edge", "edge"))


@dataclass(frozen=True)
class DecoderConfig:
    """Stage II decoder; defaults are the release (configs/model/Regression/Graph.yaml)."""

    d_model: int = 256  # release
    n_heads: int = 8  # projective-attention heads, release
    n_points: int = 8  # sampling points per head and level, release
    n_levels: int = 3  # release: strides 4/8/16
    d_ffn: int = 1024  # release
    dropout: float = 0.1  # release
    num_layers: int = 4  # release (paper: T = 4)
    max_instances: int = 10  # release: instance embeddings
    num_joints: int = 15  # Panoptic-15
    hg_modes: tuple[tuple[str, str], ...] = RELEASE_HG_MODES  # (stage-1, stage-2) per layer, release
    hg_heads: int = 4  # HypergraphConv heads, release
    offset_scale: float = 0.15  # x max(W, H) px, release
    head_init_std: float = 1e-3  # offset / confidence init std, release
    confidence_bias: float = 2.0  # confidence-logit bias init, release
    aggregation_log_weight: float = 0.5  # view aggregation: logit + 0.5 log(weight), release
    # ours: the weight is floored before that log (the release's floor is not known; this was the residual
    # clamp's lower end before 2026-12-25, so checkpoints before then used the same value)
    aggregation_weight_floor: float = 1e-6
    min_views: int = 2  # triangulate only with >= 2 valid views, release
    residual_clamp: tuple[float, float] = (1e-6, 1.0)  # log-residual feedback clamp, release
    geo_dim: int = 128  # geometric feedback width, release (= d/2)
    count_dim: int = 64  # valid-view-count sinusoidal embedding, release (= d/4)
    detach_between_layers: bool = True  # release
    half_pixel: bool = False  # release: sampling point x / W; True: (x + 0.5) / W (see node_features)
    space_center: tuple[float, float, float] = (0.0, 0.0, 800.0)  # mm, per dataset (release data configs)
    space_size: tuple[float, float, float] = (8000.0, 8000.0, 2000.0)  # mm
    # ours (keypoint mode): "detections" anchors every node on its associated 2D detection
    # (dispose.regression.anchors); "none" = the release's prior-only decoder
    anchor_mode: str = "detections"
    anchor: AnchorConfig = field(default_factory=AnchorConfig)

    def __post_init__(self) -> None:
        check_choice(self.anchor_mode, ANCHOR_MODES, "anchor_mode", "anchor mode")
        if len(self.hg_modes) != self.num_layers:
            raise DisposeInputError(f"{len(self.hg_modes)} hypergraph modes for {self.num_layers} layers",
                                    field="hg_modes", fix="give one (stage-1, stage-2) pair per layer")

    @staticmethod
    def small(**overrides) -> "DecoderConfig":
        """CPU preset: d_model 64, 4 heads x 4 points, 3 layers."""
        base = DecoderConfig(d_model=64, n_heads=4, n_points=4, d_ffn=128, num_layers=3,
                             hg_modes=RELEASE_HG_MODES[:3], geo_dim=32, count_dim=16)
        return replace(base, **overrides)


class LayerOutput(NamedTuple):
    """One decoder layer's prediction (shapes for one frame; losses may stack a leading slot dim A).

    points: (P, J, 3) refined 3D, world mm.
    reprojected: (V, P, J, 2) projection of ``points`` into every view, px (used by the 2D losses).
    reprojected_valid: (V, P, J) bool, ``points`` in front of the camera (and person valid).
    refined_uv: (V, P, J, 2) projected input joints + predicted offsets, px.
    view_valid: (V, P, J) bool, nodes used this layer (input joint projects validly).
    weights: (V, P, J) triangulation weights (sum 1 over valid views).
    residual: (P, J) triangulation residual (smallest singular value; 0 where not triangulated).
    triangulated: (P, J) bool, at least ``min_views`` valid views (else the previous 3D is kept).
    person_valid: (P,) bool.
    """

    points: torch.Tensor
    reprojected: torch.Tensor
    reprojected_valid: torch.Tensor
    refined_uv: torch.Tensor
    view_valid: torch.Tensor
    weights: torch.Tensor
    residual: torch.Tensor
    triangulated: torch.Tensor
    person_valid: torch.Tensor


class _Queries(NamedTuple):
    pos: torch.Tensor  # (B*P, J, d)
    attr_table: torch.Tensor  # (max_instances + J + G, d) hyperedge attributes
    attr_offset: torch.Tensor  # (3,) long, first row in attr_table of each hyperedge KIND_*
    instance: torch.Tensor  # (B*P,) long, each slot's instance query (its index within its frame)
    frames: int  # B, the frames the B*P slots belong to (frame-major)


class DecoderLayer(nn.Module):
    """One refinement layer; see the module docstring for its steps."""

    def __init__(self, cfg: DecoderConfig, modes: tuple[str, str]):
        super().__init__()
        d = cfg.d_model
        self.cfg = cfg
        self.query_norm = nn.LayerNorm(d)
        self.attention = ProjectiveDeformableAttention(d, cfg.n_levels, cfg.n_heads, cfg.n_points)
        self.pos_embed = nn.Linear(3, d)
        self.joint_embed = nn.Embedding(cfg.num_joints, d)
        self.ray_embed = RayEmbedding(d)
        self.anchor_embed = AnchorEmbedding(d) if cfg.anchor_mode == "detections" else None
        self.views_graph = HypergraphBlock(d, modes[0], cfg.hg_heads, cfg.dropout)
        self.head = OffsetHead(d, cfg.head_init_std, cfg.confidence_bias)
        self.aggregate = nn.Linear(d, 1)
        self.parts_graph = HypergraphBlock(d, modes[1], cfg.hg_heads, cfg.dropout)
        self.feedback = GeometricFeedback(d, cfg.geo_dim, cfg.count_dim, cfg.dropout)
        self.ffn = FeedForward(d, cfg.d_ffn, cfg.dropout)

    def _normalise_xyz(self, xyz: torch.Tensor) -> torch.Tensor:
        c = torch.tensor(self.cfg.space_center, dtype=xyz.dtype, device=xyz.device)
        s = torch.tensor(self.cfg.space_size, dtype=xyz.dtype, device=xyz.device)
        return ((xyz - c) / s + 0.5).clamp(0, 1)

    def _attend(self, maps: Sequence[PointMaps], points_norm: torch.Tensor, query: torch.Tensor,
                frames: int) -> torch.Tensor:
        """Deformable sampling of each frame's maps at its own slots' points.

        maps: L prepared maps of B*V images, frame-major; points_norm: (V, B*P, J, 2); query: (B*P, J, d)
        -> (V, B*P, J, d).
        """
        V, BP, J, _ = points_norm.shape
        n = BP // frames * J  # nodes of one frame in one view
        pts = points_norm.reshape(V, frames, n, 2).transpose(0, 1).reshape(frames * V, n, 2)
        q = query.reshape(frames, 1, n, -1).expand(frames, V, n, -1).reshape(frames * V, n, -1)
        out = self.attention.forward_prepared(maps, pts, q)  # (B*V, n, d)
        return out.reshape(frames, V, n, -1).transpose(0, 1).reshape(V, BP, J, -1)

    def forward(self, cams: Cameras, maps: Sequence[PointMaps], X: torch.Tensor, person_valid: torch.Tensor,
                target: torch.Tensor, queries: _Queries,
                anchors: torch.Tensor | None = None) -> tuple[LayerOutput, torch.Tensor]:
        """X: (B*P, J, 3) input joints (cams dtype), person_valid: (B*P,), target: (B*P, J, d), anchors:
        (V, B*P, J, 3) or None, maps: L prepared maps (:func:`prepare_point_maps`) of B*V images (B =
        ``queries.frames``, frame-major) -> (LayerOutput, new target)."""
        cfg = self.cfg
        V = cams.num_views
        P, J, _ = X.shape
        dt = target.dtype
        # 1. projection and validity
        uv, depth = cams.project(X)  # (V, P, J, 2), (V, P, J)
        anchored = self.anchor_embed is not None
        if anchored:
            has = (anchors[..., 2] > 0) & person_valid[None, :, None]  # (V, P, J)
            valid = (depth > MIN_DEPTH_MM) & (cams.inside_image(uv) | has) & person_valid[None, :, None]
            box = anchor_box_size(anchors, cams.image_size, cfg.anchor.min_box_frac)  # (V, P) px
        else:
            valid = (depth > MIN_DEPTH_MM) & cams.inside_image(uv) & person_valid[None, :, None]
        size = cams.image_size.to(uv.dtype)[:, None, None, :]  # (V, 1, 1, 2)
        uv_in = torch.minimum(uv.clamp(min=-0.5), size - 0.5)
        points_norm = pixels_to_norm(uv_in, size, cfg.half_pixel).to(dt)  # (V, P, J, 2)
        # 2. deformable sampling + embeddings
        query = self.query_norm(target + queries.pos)  # (B*P, J, d)
        feats = self._attend(maps, points_norm.reshape(V, P, J, 2), query, queries.frames) * valid[..., None].to(dt)
        x_cam = world_to_camera(X.reshape(-1, 3).to(cams.dtype), cams.R, cams.t).reshape(V, P, J, 3)
        rays = nn.functional.normalize(x_cam, dim=-1).to(dt)
        feats = (feats + self.pos_embed(self._normalise_xyz(X.to(dt))) + self.joint_embed.weight
                 + self.ray_embed(rays))
        if anchored:
            a_in = anchor_features(anchors.to(uv.dtype), uv, box, cfg.anchor).to(dt)
            feats = feats + self.anchor_embed(a_in) * valid[..., None].to(dt)
        # 3. stage-1 multi-view hypergraph
        g1 = multiview_incidence(valid, queries.instance)
        attr1 = queries.attr_table[queries.attr_offset[g1.kind] + g1.slot]  # (E1, d)
        feats = self.views_graph(feats.reshape(V * P * J, -1), g1, attr1).reshape(V, P, J, -1)
        # 4. offsets, confidences, triangulation weights
        scale = cfg.offset_scale * cams.image_size.max(dim=-1).values.to(dt)  # (V,)
        if anchored:  # residual on the anchor: refined = anchor + correction (heatmap path where none)
            scale = torch.where(has, (cfg.anchor.correction_scale * box).to(dt)[..., None], scale[:, None, None])
            offset, logit = self.head(feats, scale)
            refined_uv = torch.where(has[..., None], anchors[..., :2].to(uv.dtype), uv) + offset.to(uv.dtype)
            tri_logit = logit + anchor_prior_logit(anchors[..., 2].to(dt), cfg.anchor)
        else:
            offset, logit = self.head(feats, scale)
            refined_uv = uv + offset.to(uv.dtype)
            tri_logit = logit
        weights = masked_softmax(tri_logit, valid, dim=0)  # (V, P, J)
        gate = torch.sigmoid(logit)
        # 5. geometry update
        num_views = valid.sum(0)  # (P, J)
        tri = triangulate(cams, refined_uv, weights.to(uv.dtype))
        triangulated = tri.valid & (num_views >= cfg.min_views)
        X_new = torch.where(triangulated[..., None], tri.points.to(X.dtype), X)
        residual = torch.where(triangulated, tri.residual, torch.zeros_like(tri.residual))
        # 6. view aggregation
        gated = feats * gate[..., None]
        agg_logit = self.aggregate(gated)[..., 0] + cfg.aggregation_log_weight * torch.log(
            weights.detach().clamp(min=cfg.aggregation_weight_floor))
        agg = (masked_softmax(agg_logit, valid, dim=0)[..., None] * gated).sum(0)  # (P, J, d)
        # 7. stage-2 person-part hypergraph
        g2 = person_part_incidence(person_valid[:, None].expand(P, J), instance=queries.instance)
        attr2 = queries.attr_table[queries.attr_offset[g2.kind] + g2.slot]  # (E2, d)
        agg = self.parts_graph(agg.reshape(P * J, -1), g2, attr2).reshape(P, J, -1)
        # 8. feature update
        lo, hi = cfg.residual_clamp
        log_res = torch.log(residual.detach().to(dt).clamp(lo, hi))
        target = target + self.feedback(agg, self._normalise_xyz(X_new.detach().to(dt)), log_res, num_views)
        target = self.ffn(target)
        reproj, depth_new = cams.project(X_new)
        out = LayerOutput(points=X_new, reprojected=reproj,
                          reprojected_valid=(depth_new > MIN_DEPTH_MM) & person_valid[None, :, None],
                          refined_uv=refined_uv, view_valid=valid, weights=weights, residual=residual,
                          triangulated=triangulated, person_valid=person_valid)
        return out, target


class HypergraphPoseDecoder(nn.Module):
    """Iterative multi-view pose refinement from roots (Stage II)."""

    def __init__(self, cfg: DecoderConfig = DecoderConfig()):
        super().__init__()
        self.cfg = cfg
        d, G = cfg.d_model, len(PANOPTIC15_PART_GROUPS)
        # learned queries: first half positional query, second half content target / hyperedge attribute
        self.joint_query = nn.Embedding(cfg.num_joints, 2 * d)
        self.instance_query = nn.Embedding(cfg.max_instances, 2 * d)
        self.part_query = nn.Embedding(G, 2 * d)
        self.layers = nn.ModuleList([DecoderLayer(cfg, tuple(m)) for m in cfg.hg_modes])

    def _queries(self, P: int, frames: int = 1) -> tuple[_Queries, torch.Tensor]:
        """Queries of ``frames`` frames of P slots each (frame-major) and their (B*P, J, d) content targets."""
        d = self.cfg.d_model
        q = self.joint_query.weight[None] + self.instance_query.weight[:P, None]  # (P, J, 2d)
        pos, target = q[..., :d], q[..., d:]
        table = torch.cat([self.instance_query.weight[:, d:], self.joint_query.weight[:, d:],
                           self.part_query.weight[:, d:]])
        first = {KIND_PERSON: 0, KIND_JOINT: self.cfg.max_instances,
                 KIND_PART: self.cfg.max_instances + self.cfg.num_joints}
        offsets = torch.tensor([first[k] for k in sorted(first)], dtype=torch.long, device=table.device)
        instance = torch.arange(P, device=table.device).repeat(frames)
        if frames > 1:
            pos, target = pos.repeat(frames, 1, 1), target.repeat(frames, 1, 1)
        return _Queries(pos, table, offsets, instance, frames), target

    def forward(self, cams: Cameras, features: FeatureMaps | Sequence[torch.Tensor], roots: torch.Tensor,
                root_valid: torch.Tensor | None = None, prior: torch.Tensor | None = None,
                anchors: torch.Tensor | None = None) -> list[LayerOutput]:
        """Refine poses initialised from a prior at the roots (one frame).

        Args:
            cams: V cameras (the pixel frame of the features; augmented cameras for augmented views).
            features: :class:`FeatureMaps` or ``n_levels`` maps (V, d_model, H_l, W_l) covering each image.
            roots: (P, 3) root positions, world mm (detached; invalid slots may hold anything).
            root_valid: (P,) bool; default all valid.
            prior: (J, 3) root-relative initial pose (default the release mean pose).
            anchors: (V, P, J, 3) associated 2D detection of each slot per view, px + score (0 = none),
                used when ``anchor_mode == "detections"`` (None: no slot has an anchor).

        Returns:
            ``num_layers`` :class:`LayerOutput`, first layer first.
        """
        check_shape(roots, "P 3", name="roots")
        return self.forward_batch(cams, features, roots[None], None if root_valid is None else root_valid[None],
                                  prior, None if anchors is None else anchors[:, None])

    def forward_batch(self, cams: Cameras, features: FeatureMaps | Sequence[torch.Tensor], roots: torch.Tensor,
                      root_valid: torch.Tensor | None = None, prior: torch.Tensor | None = None,
                      anchors: torch.Tensor | None = None) -> list[LayerOutput]:
        """Refine the slots of B frames seen by the same cameras at once (see the module docstring).

        Args:
            cams: the V cameras of every frame.
            features: ``n_levels`` maps (B*V, d_model, H_l, W_l), frame-major (frame b's views at b*V..b*V+V-1).
            roots: (B, P, 3) world mm, P <= ``max_instances`` slots per frame; root_valid: (B, P) bool
                (default all; pad frames with fewer people with invalid slots).
            prior: (J, 3) root-relative initial pose (default the release mean pose).
            anchors: (V, B, P, J, 3) px + score (0 = none), or None.

        Returns:
            ``num_layers`` :class:`LayerOutput` whose person dimension holds the B*P slots, frame-major
            (e.g. points (B*P, J, 3), weights (V, B*P, J)); frame b's slots are rows b*P..b*P+P-1.
        """
        cfg = self.cfg
        maps = tuple(features.maps if isinstance(features, FeatureMaps) else features)
        dims = {"V": cams.num_views}
        check_shape(roots, "B P 3", dims, "roots")
        B, P = dims["B"], dims["P"]
        if P > cfg.max_instances:
            raise DisposeInputError(f"{P} person slots, but the decoder has {cfg.max_instances} instance queries",
                                    field="roots", fix=f"pass at most {cfg.max_instances} roots (keep the best)")
        if len(maps) != cfg.n_levels:
            raise DisposeInputError(f"{len(maps)} feature levels, expected {cfg.n_levels}", field="features",
                                    fix="use an encoder with DecoderConfig.n_levels levels")
        dims["BV"] = B * cams.num_views
        for i, m in enumerate(maps):
            check_shape(m, f"BV {cfg.d_model} H{i} W{i}", dims, f"features[{i}]")
        if root_valid is None:
            root_valid = torch.ones(B, P, dtype=torch.bool, device=roots.device)
        check_shape(root_valid, "B P", dims, "root_valid")
        root_valid = root_valid.bool().reshape(B * P)
        roots = roots.reshape(B * P, 3)
        roots = torch.where(root_valid[:, None], roots.detach(), torch.zeros_like(roots)).to(cams.dtype)
        if cfg.anchor_mode == "detections":
            if anchors is None:
                anchors = roots.new_zeros(cams.num_views, B, P, cfg.num_joints, 3)
            check_shape(anchors, f"V B P {cfg.num_joints} 3", dims, "anchors")
            anchors = torch.nan_to_num(anchors.detach().to(cams.dtype)).reshape(cams.num_views, B * P, -1, 3)
        X = place_prior(roots, prior)
        queries, target = self._queries(P, B)
        point_maps = [prepare_point_maps(m) for m in maps]  # laid out once for all layers
        outputs = []
        for layer in self.layers:
            out, target = layer(cams, point_maps, X, root_valid, target, queries, anchors)
            outputs.append(out)
            X = out.points.detach() if cfg.detach_between_layers else out.points
        return outputs
