"""Stage II model: keypoint-heatmap encoder + hypergraph pose decoder, and its inference API.

Dimension legend: V views, M detections per view (padded), P person slots, J = 15
joints (Panoptic-15), T decoder layers. World mm, z up; image pixels.

:class:`Stage2Model` renders the 2D detections of every view as heatmaps
(:meth:`KeypointHeatmapEncoder.encode_keypoints`, any detector once converted to
Panoptic-15: COCO-17, BODY25 grouped people, ...), encodes them and refines a mean
pose placed at each root (:class:`HypergraphPoseDecoder`). ``forward`` is the
training entry (one frame, one augmentation slot); :meth:`Stage2Model.refine` is
inference (``torch.inference_mode``) from a :class:`~dispose.data.frames.Frame` or
prepared :class:`Stage2Inputs`.

:func:`load_stage2` reads a shipped checkpoint (``<name>.safetensors`` + the
``<name>.yaml`` :class:`Stage2Config` beside it, as written by
:func:`dispose.training.checkpoint.export_weights`); :func:`make_stage2_refiner`
turns it into ``refiner(frame, roots_like) -> RefinedPeople``.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, NamedTuple, Sequence

import numpy as np
import safetensors.torch
import torch
from torch import nn

from dispose.checks import check_shape
from dispose.configio import load_config
from dispose.data.frames import Frame
from dispose.data.skeletons import PANOPTIC15
from dispose.errors import DisposeInputError
from dispose.threads import torch_threads
from dispose.geometry import Cameras
from dispose.regression.anchors import gather_anchors
from dispose.regression.decoder import RELEASE_HG_MODES, DecoderConfig, HypergraphPoseDecoder, LayerOutput
from dispose.regression.encoder import KeypointEncoderConfig, KeypointHeatmapEncoder
from dispose.solvers.completion import CompletionConfig, complete_single_view_joints

NUM_JOINTS = 15
# Hip joints (Panoptic-15 l_hip, r_hip): their midpoint stands in for a missing mid-hip root.
HIP_JOINTS = (6, 12)
DEFAULT_CHECKPOINT_DIR = Path(__file__).resolve().parent.parent / "checkpoints" / "stage2"
DEFAULT_WEIGHTS_NAME = "stage2.safetensors"


@dataclass(frozen=True)
class Stage2Config:
    """Encoder + decoder settings of a Stage II model (saved as YAML beside its weights).

    ``encoder.out_channels`` must equal ``decoder.d_model`` and ``encoder.num_levels``
    ``decoder.n_levels``. Defaults: the release's decoder widths (d 256, 4 layers); see
    :meth:`small` / :meth:`fast` for CPU presets.
    """

    encoder: KeypointEncoderConfig = field(default_factory=KeypointEncoderConfig)
    decoder: DecoderConfig = field(default_factory=DecoderConfig)

    def __post_init__(self) -> None:
        if self.encoder.out_channels != self.decoder.d_model:
            raise DisposeInputError(f"encoder.out_channels={self.encoder.out_channels} but decoder.d_model="
                                    f"{self.decoder.d_model}", field="encoder.out_channels",
                                    fix="use the same width for both")
        if self.encoder.num_levels != self.decoder.n_levels:
            raise DisposeInputError(f"encoder.num_levels={self.encoder.num_levels} but decoder.n_levels="
                                    f"{self.decoder.n_levels}", field="encoder.num_levels",
                                    fix="use the same number of feature levels for both")

    @staticmethod
    def small() -> "Stage2Config":
        """CPU training preset of the regression layer (d 64, 3 layers, stride-8 canvas)."""
        return Stage2Config(KeypointEncoderConfig.small(), DecoderConfig.small())

    @staticmethod
    def fast() -> "Stage2Config":
        """The shipped preset: d 32, 2 layers, 2 levels on a stride-16 canvas, detection anchors (speed at
        Shelf scale: ~20 ms per frame of 5 views and 4 people on one core)."""
        enc = KeypointEncoderConfig(out_channels=32, hidden_channels=16, num_levels=2, canvas_stride=16, sigma=1.5)
        dec = DecoderConfig.small(d_model=32, n_heads=4, n_points=4, n_levels=2, d_ffn=64, num_layers=2,
                                  hg_modes=RELEASE_HG_MODES[:2], geo_dim=16, count_dim=8, anchor_mode="detections")
        return Stage2Config(enc, dec)


class Stage2Inputs(NamedTuple):
    """Network inputs of one frame: cameras and padded Panoptic-15 detections (V, M, J, 3) px + score."""

    cameras: Cameras
    keypoints: torch.Tensor


class Refinement(NamedTuple):
    """:meth:`Stage2Model.refine` output.

    poses: (P, J, 3) world mm (cameras' dtype), the last layer's points.
    valid: (P, J) bool, joints triangulated by at least one layer (others keep the prior) of valid slots.
    layers: T :class:`LayerOutput` (deep-supervision outputs).
    """

    poses: torch.Tensor
    valid: torch.Tensor
    layers: list[LayerOutput]


def stack_detections(views: Sequence[Any], num_joints: int = NUM_JOINTS) -> torch.Tensor:
    """(V, M, J, 3) float32 padded stack of per-view (N_v, J, 3) detections (``ViewDetections`` or arrays).

    M = max(1, max_v N_v); padding rows are zeros (score 0 = not rendered).
    """
    arrays = [np.asarray(getattr(v, "poses", v), dtype=np.float32) for v in views]
    for i, a in enumerate(arrays):
        if a.ndim != 3 or a.shape[1:] != (num_joints, 3):
            raise DisposeInputError(f"view {i}: detections have shape {a.shape}", field="poses",
                                    fix=f"convert detections to Panoptic-15 (N, {num_joints}, 3) first")
    M = max([1] + [a.shape[0] for a in arrays])
    out = np.zeros((len(arrays), M, num_joints, 3), dtype=np.float32)
    for v, a in enumerate(arrays):
        out[v, : a.shape[0]] = a
    return torch.from_numpy(np.nan_to_num(out))


def inputs_from_frame(frame: Frame) -> Stage2Inputs:
    """:class:`Stage2Inputs` of a frame's 2D detections (never its ground truth)."""
    if len(frame.views) != frame.cameras.num_views:
        raise DisposeInputError(f"frame {frame.index}: {len(frame.views)} views for {frame.cameras.num_views} "
                                "cameras", field="views", fix="pass one ViewDetections per camera")
    return Stage2Inputs(frame.cameras, stack_detections(frame.views))


# LayerOutput fields with a leading view dimension (concatenated over chunks along dim 1).
_VIEW_FIELDS = ("reprojected", "reprojected_valid", "refined_uv", "view_valid", "weights")


def _cat_chunks(outs: Sequence[LayerOutput]) -> LayerOutput:
    """One layer's outputs of person-slot chunks, concatenated over the person dimension."""
    if len(outs) == 1:
        return outs[0]
    return LayerOutput(*(torch.cat(vals, dim=1 if name in _VIEW_FIELDS else 0)
                         for name, vals in zip(LayerOutput._fields, zip(*outs))))


class Stage2Model(nn.Module):
    """Keypoint-mode Stage II: ``forward(cams, keypoints, roots, root_valid) -> [LayerOutput] * T``."""

    def __init__(self, cfg: Stage2Config = Stage2Config()):
        super().__init__()
        self.cfg = cfg
        self.encoder = KeypointHeatmapEncoder(cfg.encoder)
        self.decoder = HypergraphPoseDecoder(cfg.decoder)

    @property
    def max_instances(self) -> int:
        return self.cfg.decoder.max_instances

    def forward(self, cams: Cameras, keypoints: torch.Tensor, roots: torch.Tensor,
                root_valid: torch.Tensor | None = None, anchors: torch.Tensor | None = None) -> list[LayerOutput]:
        """One frame (one augmentation slot).

        Args:
            cams: V cameras (augmented cameras for an augmented slot).
            keypoints: (V, M, J, 3) detections in those cameras' pixels, score 0 = missing/padding.
            roots: (P, 3) world mm, P <= ``max_instances``; root_valid: (P,) bool (default all).
            anchors: (V, P, J, 3) associated detection of each slot per view (score 0 = none), for
                ``anchor_mode == "detections"``; see :mod:`dispose.regression.anchors`.

        Returns:
            T :class:`LayerOutput`, first layer first; an empty list when P = 0.
        """
        check_shape(keypoints, f"V M {self.cfg.encoder.num_joints} 3", {"V": cams.num_views}, "keypoints")
        if roots.shape[0] == 0:
            return []
        features = self.encoder.encode_keypoints(keypoints.to(torch.float32), cams.image_size)
        return self.decoder(cams, features, roots.to(cams.dtype), root_valid, anchors=anchors)

    def refine(self, frame_or_inputs: Frame | Stage2Inputs, roots: torch.Tensor | np.ndarray,
               root_valid: torch.Tensor | np.ndarray | None = None,
               anchors: torch.Tensor | np.ndarray | None = None) -> Refinement:
        """Inference: refine poses from roots (eval mode, ``torch.inference_mode``).

        ``anchors`` (V, P, J, 3): each slot's associated detection per view (:func:`gather_anchors`).
        P may exceed ``max_instances``: the slots are then decoded in chunks over shared features.
        """
        inputs = inputs_from_frame(frame_or_inputs) if isinstance(frame_or_inputs, Frame) else frame_or_inputs
        cams = inputs.cameras
        roots = torch.as_tensor(np.asarray(roots, dtype=np.float64) if not torch.is_tensor(roots) else roots)
        roots = roots.to(cams.dtype).reshape(-1, 3)
        P = roots.shape[0]
        rv = torch.ones(P, dtype=torch.bool) if root_valid is None else torch.as_tensor(root_valid).bool()
        check_shape(rv, "P", {"P": P}, "root_valid")
        rv = rv & torch.isfinite(roots).all(-1)
        roots = torch.where(rv[:, None], roots, torch.zeros_like(roots))
        if anchors is not None:
            anchors = torch.as_tensor(anchors).to(cams.dtype)
            check_shape(anchors, f"V P {NUM_JOINTS} 3", {"V": cams.num_views, "P": P}, "anchors")
        was_training = self.training
        self.eval()
        try:
            with torch.inference_mode():
                features = self.encoder.encode_keypoints(inputs.keypoints.to(torch.float32), cams.image_size)
                chunks = [self.decoder(cams, features, roots[s:s + self.max_instances], rv[s:s + self.max_instances],
                                       anchors=None if anchors is None else anchors[:, s:s + self.max_instances])
                          for s in range(0, P, self.max_instances)]
        finally:
            self.train(was_training)
        if not chunks:
            return Refinement(roots.new_zeros(0, NUM_JOINTS, 3), torch.zeros(0, NUM_JOINTS, dtype=torch.bool), [])
        layers = [_cat_chunks([c[t] for c in chunks]) for t in range(len(chunks[0]))]
        valid = torch.stack([out.triangulated for out in layers]).any(0) & rv[:, None]
        return Refinement(layers[-1].points, valid, layers)




def roots_from_poses(poses: np.ndarray, valid: np.ndarray | None = None,
                     root: int = PANOPTIC15.root) -> tuple[np.ndarray, np.ndarray]:
    """(P, 3) mid-hip roots of (P, 15, 3) poses and (P,) validity.

    The root joint when valid, else the midpoint of the hips when both are valid, else invalid.
    """
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (NUM_JOINTS, 3):
        raise DisposeInputError(f"poses must be (P, 15, 3), got {poses.shape}", field="poses",
                                fix="pass Panoptic-15 poses in mm")
    v = np.isfinite(poses).all(-1) if valid is None else (np.asarray(valid, bool) & np.isfinite(poses).all(-1))
    hips = v[:, list(HIP_JOINTS)].all(-1)
    mid = poses[:, list(HIP_JOINTS)].mean(1)
    roots = np.where(v[:, root, None], poses[:, root], np.where(hips[:, None], mid, 0.0))
    return np.nan_to_num(roots), v[:, root] | hips


# ----------------------------------------------------------------------------- loading and the refiner

def _resolve_weights(path: Path) -> Path:
    if path.is_file():
        return path
    if path.is_dir():
        for name in (DEFAULT_WEIGHTS_NAME, "model.safetensors"):
            if (path / name).is_file():
                return path / name
    raise DisposeInputError("no Stage II weights found", file=path,
                            fix=f"pass a .safetensors file (with its .yaml config beside it) or a folder holding "
                                f"{DEFAULT_WEIGHTS_NAME} or model.safetensors (a `dispose train stage2` output)")


def load_stage2(checkpoint: str | Path | None = None) -> Stage2Model:
    """Load a Stage II model (eval mode) from ``<weights>.safetensors`` + ``<weights>.yaml``.

    Args:
        checkpoint: a ``.safetensors`` file, or a folder holding ``stage2.safetensors`` (shipped) or
            ``model.safetensors`` (a training run's output folder); default: the shipped checkpoint.
    """
    weights = _resolve_weights(Path(checkpoint) if checkpoint is not None else DEFAULT_CHECKPOINT_DIR)
    cfg_path = weights.with_suffix(".yaml")
    if not cfg_path.is_file():
        raise DisposeInputError("the model config is missing beside the weights", file=cfg_path,
                                fix="keep the .yaml written with the .safetensors")
    model = Stage2Model(load_config(Stage2Config, cfg_path))
    try:
        state = safetensors.torch.load_file(str(weights))
    except Exception as e:  # safetensors raises its own error types on corrupt files
        raise DisposeInputError(f"cannot read weights: {e}", file=weights, fix="re-export the checkpoint") from None
    own = model.state_dict()
    bad = sorted(set(own) ^ set(state)) + sorted(k for k in own if k in state and own[k].shape != state[k].shape)
    if bad:
        raise DisposeInputError(f"weights do not match the config ({len(bad)} keys, e.g. {bad[:3]})", file=weights,
                                fix="use the .yaml written together with these weights")
    model.load_state_dict(state)
    return model.eval()


class RefinedPeople(NamedTuple):
    """Refiner output for one frame: poses (P, 15, 3) mm, valid (P, 15) bool, scores (P,)."""

    poses: np.ndarray
    valid: np.ndarray
    scores: np.ndarray


class _Slots(NamedTuple):
    roots: np.ndarray  # (P, 3) mm
    ok: np.ndarray  # (P,) bool, usable root
    scores: np.ndarray  # (P,)
    poses: np.ndarray | None  # (P, 15, 3) input poses (fallback for joints Stage II cannot triangulate)
    edges: np.ndarray | None  # (P, V) detection per view, -1 = none


def _roots_like(roots_like: Any) -> _Slots:
    """Roots, validity, scores (+ poses and edges when given) of roots, poses or a FramePrediction-like object."""
    scores = getattr(roots_like, "scores", None)
    edges = getattr(roots_like, "edges", None)
    if hasattr(roots_like, "roots"):
        arr, valid = np.asarray(roots_like.roots, dtype=np.float64).reshape(-1, 3), None
    elif hasattr(roots_like, "poses"):
        arr, valid = np.asarray(roots_like.poses, dtype=np.float64), getattr(roots_like, "valid", None)
    else:
        arr, valid = np.asarray(roots_like, dtype=np.float64), None
    if arr.ndim == 3:
        roots, ok = roots_from_poses(arr, valid)
    elif arr.ndim == 2 and arr.shape[1] == 3:
        roots, ok = np.nan_to_num(arr), np.isfinite(arr).all(-1)
    else:
        raise DisposeInputError(f"roots must be (P, 3) or poses (P, 15, 3), got {arr.shape}", field="roots",
                                fix="pass Stage I roots, a FramePrediction or (P, 15, 3) poses")
    sc = np.ones(len(roots)) if scores is None else np.asarray(scores, dtype=np.float64).reshape(-1)
    poses = arr if arr.ndim == 3 else None
    if edges is not None:
        edges = np.asarray(edges, dtype=np.int64)
        if edges.ndim != 2 or edges.shape[0] != len(roots):
            raise DisposeInputError(f"edges must be (P={len(roots)}, V), got {edges.shape}", field="edges",
                                    fix="pass the association's (P, V) detection indices, -1 = none")
    return _Slots(roots, ok, sc, poses, edges)


class Stage2Refiner:
    """``refiner(frame, roots_like) -> RefinedPeople``: Stage II poses from any roots.

    ``roots_like``: (P, 3) roots, (P, 15, 3) poses (mid-hip taken) or an object with ``roots`` or
    ``poses`` (+ optional ``valid``, ``scores``, ``edges``), e.g. a FramePrediction of Stage I or a
    solver. Scores are passed through (1 when absent); slots without a usable root are dropped.

    With ``edges`` (P, V) (detection index per view, -1 = none) and a :class:`Frame`, the associated
    detections are the decoder's anchors (``anchor_mode="detections"``). Joints that no layer could
    triangulate take the input pose's joint (also an imputed one) when ``roots_like`` carries poses
    (``fallback_to_input``),
    else they keep the prior; ``valid`` marks the triangulated ones only.

    With anchors and input poses, a joint counts as triangulated only when at least
    ``min_anchored_views`` of the person's associated detections have it (score >= the decoder's
    ``anchor.min_score``): the decoder also "triangulates" joints seen in one associated view, from
    unanchored heatmap evidence, and such points are worse than the input's (e.g. the pipeline's
    single-view completion on the ray, :mod:`dispose.solvers.completion`). A joint with exactly one
    associated view is re-placed on that view's ray at the mean bone length from its trusted parent
    (the solution nearer Stage II's point; ``complete_single_view``), or keeps Stage II's point when
    no parent is trusted; joints of no associated view keep the input.
    """

    def __init__(self, model: Stage2Model, threads: int | None = None, fallback_to_input: bool = True,
                 min_anchored_views: int = 2, complete_single_view: bool = True):
        self.model = model.eval()
        self.threads = threads
        self.fallback_to_input = fallback_to_input
        # ours: the base triangulation's (and the decoder's) two-view minimum, applied to the associated
        # detections; 0 = trust every joint the decoder triangulated (the behaviour before)
        self.min_anchored_views = min_anchored_views
        # ours: joints of exactly one associated view: re-place on that view's ray at bone length
        self.complete_single_view = complete_single_view

    def __call__(self, frame: Frame | Stage2Inputs, roots_like: Any) -> RefinedPeople:
        slots = _roots_like(roots_like)
        ok = slots.ok
        roots, scores = slots.roots[ok], slots.scores[ok]
        anchors = None
        if slots.edges is not None and isinstance(frame, Frame) and self.model.cfg.decoder.anchor_mode != "none":
            anchors = gather_anchors([v.poses for v in frame.views], slots.edges[ok], NUM_JOINTS)
        with torch_threads(self.threads):
            out = self.model.refine(frame, roots, anchors=anchors)
        poses = out.poses.detach().cpu().numpy().astype(np.float64)
        valid = out.valid.cpu().numpy()
        if self.fallback_to_input and slots.poses is not None:
            inputs = slots.poses[ok]
            filled = valid
            if anchors is not None and self.min_anchored_views > 0:
                poses, valid, filled = self._anchored_joints_only(frame.cameras, anchors, poses, valid, inputs)
            use_input = ~filled & np.isfinite(inputs).all(-1)
            poses = np.where(use_input[..., None], inputs, poses)
        return RefinedPeople(poses, valid, scores)

    def _anchored_joints_only(self, cams: Cameras, anchors: torch.Tensor, poses: np.ndarray, valid: np.ndarray,
                              inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Keep Stage II's joints triangulated from >= ``min_anchored_views`` associated detections.

        A joint seen in one associated view lies on that view's ray, but its depth along it is
        not measured: it is re-placed on the ray at bone length from its (Stage II) parent, the
        solution nearer Stage II's point (:func:`complete_single_view_joints`), as the pipeline does.
        A single-view joint without a trusted parent keeps Stage II's point. Returns (P, J, 3) poses, (P, J) ``valid`` (the kept joints of
        >= ``min_anchored_views`` views) and (P, J) ``filled`` (valid or single-view: not valid, but
        placed); the joints not filled (no associated view) are left to the input fallback.
        """
        min_score = self.model.cfg.decoder.anchor.min_score
        det = torch.as_tensor(anchors).detach().cpu().double().numpy()  # (V, P, J, 3)
        seen = anchored_views(det, min_score)  # (P, J)
        known = valid & (seen >= self.min_anchored_views)
        if not self.complete_single_view:
            return poses, known, known
        single = valid & (seen == 1)
        start = np.where(known[..., None], poses, np.nan_to_num(inputs))
        completed_poses, completed = complete_single_view_joints(
            cams, det, start, known, poses, CompletionConfig(min_score=min_score), eligible=single)
        # single-view joints without a trusted parent cannot be re-placed: Stage II's point stands
        return np.where(completed[..., None], completed_poses, poses), known, known | single


def anchored_views(anchors: torch.Tensor | np.ndarray, min_score: float) -> np.ndarray:
    """(P, J) int: how many views' associated detections have each joint, from (V, P, J, 3) anchors."""
    scores = torch.as_tensor(anchors)[..., 2].detach().cpu().numpy()
    return (scores >= min_score).sum(0)


def make_stage2_refiner(checkpoint: str | Path | None = None, threads: int | None = None) -> Stage2Refiner:
    """A :class:`Stage2Refiner` of the checkpoint (default: the shipped one); see :func:`load_stage2`."""
    return Stage2Refiner(load_stage2(checkpoint), threads)


def with_decoder(cfg: Stage2Config, **overrides) -> Stage2Config:
    """``cfg`` with decoder fields replaced (e.g. ``dropout=0.0`` for tests)."""
    return replace(cfg, decoder=replace(cfg.decoder, **overrides))
