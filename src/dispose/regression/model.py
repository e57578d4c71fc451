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

from collections.abc import Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import nn

from dispose.assignment.candidates import HIPS, single_hip_roots
from dispose.checks import check_equal_fields, check_shape
from dispose.configio import load_config, read_yaml
from dispose.data.frames import Frame
from dispose.data.skeletons import PANOPTIC15
from dispose.errors import DisposeInputError
from dispose.geometry import Cameras, camera_groups
from dispose.regression.decoder import (
    RELEASE_HG_MODES,
    DecoderConfig,
    HypergraphPoseDecoder,
    LayerOutput,
)
from dispose.regression.encoder import KeypointEncoderConfig, KeypointHeatmapEncoder
from dispose.weights import apply_weights, check_safetensors, read_safetensors

NUM_JOINTS = 15
# Hip joints (Panoptic-15 l_hip, r_hip): their midpoint stands in for a missing mid-hip root.
HIP_JOINTS = HIPS  # (l_hip, r_hip) of Panoptic-15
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
        check_equal_fields("encoder.out_channels", self.encoder.out_channels, "decoder.d_model", self.decoder.d_model,
                           "use the same width for both")
        check_equal_fields("encoder.num_levels", self.encoder.num_levels, "decoder.n_levels", self.decoder.n_levels,
                           "use the same number of feature levels for both")

    @staticmethod
    def small() -> Stage2Config:
        """CPU training preset of the regression layer (d 64, 3 layers, stride-8 canvas)."""
        return Stage2Config(KeypointEncoderConfig.small(), DecoderConfig.small())

    @staticmethod
    def fast() -> Stage2Config:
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


# LayerOutput fields with a leading view dimension (person dimension 1).
_VIEW_FIELDS = ("reprojected", "reprojected_valid", "refined_uv", "view_valid", "weights")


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
        features = self.encoder.encode_keypoints(keypoints.to(self.dtype), cams.image_size)
        return self.decoder(cams, features, roots.to(cams.dtype), root_valid, anchors=anchors)

    @property
    def dtype(self) -> torch.dtype:
        """The network's floating dtype (float32 as shipped; heatmaps are rendered in it)."""
        return self.decoder.joint_query.weight.dtype

    @contextmanager
    def _inference(self):
        """Eval mode and ``torch.inference_mode`` for a block; switches modes only when training."""
        was_training = self.training
        if was_training:
            self.eval()
        try:
            with torch.inference_mode():
                yield
        finally:
            if was_training:
                self.train()

    def refine(self, frame_or_inputs: Frame | Stage2Inputs, roots: torch.Tensor | np.ndarray,
               root_valid: torch.Tensor | np.ndarray | None = None,
               anchors: torch.Tensor | np.ndarray | None = None) -> Refinement:
        """Inference: refine poses from roots (eval mode, ``torch.inference_mode``).

        ``roots`` (P, 3) world mm; ``root_valid`` (P,) bool; ``anchors`` (V, P, J, 3): each slot's
        associated detection per view (:func:`gather_anchors`). P may exceed ``max_instances``: the
        slots are then decoded in chunks over shared features. Same as :meth:`refine_batch` of one frame.
        """
        return self.refine_batch([frame_or_inputs], [roots], [root_valid], [anchors])[0]

    def refine_batch(self, frames: Sequence[Frame | Stage2Inputs], roots: Sequence[torch.Tensor | np.ndarray],
                     root_valid: Sequence[torch.Tensor | np.ndarray | None] | None = None,
                     anchors: Sequence[torch.Tensor | np.ndarray | None] | None = None) -> list[Refinement]:
        """:meth:`refine` of many frames at once: one encoder call and one decoder run per camera rig.

        Args:
            frames: F frames (or :class:`Stage2Inputs`); frames whose cameras are equal are batched
                together (:func:`camera_groups`), so a batch may mix rigs.
            roots: F arrays (P_f, 3) world mm; root_valid: F (P_f,) bool or None (default all).
            anchors: F (V_f, P_f, J, 3) or None, as for :meth:`refine`.

        Returns:
            F :class:`Refinement`, as :meth:`refine` of each frame alone gives (equal up to float rounding).
        """
        F = len(frames)
        root_valid = [None] * F if root_valid is None else list(root_valid)
        anchors = [None] * F if anchors is None else list(anchors)
        if not len(roots) == len(root_valid) == len(anchors) == F:
            raise DisposeInputError(f"{F} frames but {len(roots)} roots, {len(root_valid)} root_valid and "
                                    f"{len(anchors)} anchors", field="roots", fix="pass one entry per frame")
        items = [self._slots(*args) for args in zip(frames, roots, root_valid, anchors)]
        out: list[Refinement | None] = [None] * F
        with self._inference():
            for group in camera_groups([it.inputs.cameras for it in items]):
                for k, ref in zip(group, self._refine_group([items[k] for k in group])):
                    out[k] = ref
        return out

    def _slots(self, frame_or_inputs: Frame | Stage2Inputs, roots: torch.Tensor | np.ndarray,
               root_valid: torch.Tensor | np.ndarray | None, anchors: torch.Tensor | np.ndarray | None) -> _FrameSlots:
        """Checked inputs of one frame (invalid or non-finite roots zeroed and marked invalid)."""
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
        return _FrameSlots(inputs, roots, rv, anchors)

    def _refine_group(self, items: Sequence[_FrameSlots]) -> list[Refinement]:
        """Frames of one camera rig: their slots in chunks of <= ``max_instances`` (one chunk per batch
        entry, padded with invalid slots to the largest chunk), decoded in one batched run."""
        cams = items[0].inputs.cameras
        V, cap = cams.num_views, self.max_instances
        # (frame, first slot, slot count) of every chunk
        chunks = [(k, s, min(cap, len(it.roots) - s))
                  for k, it in enumerate(items) for s in range(0, len(it.roots), cap)]
        if not chunks:
            return [_empty_refinement(it.roots) for it in items]
        coded = sorted({k for k, _, _ in chunks})  # frames with slots: their views are encoded
        keypoints = _pad_cat([items[k].inputs.keypoints for k in coded], dim=1).to(self.dtype)  # (F', V, M, J, 3)
        features = self.encoder.encode_keypoints(keypoints.flatten(0, 1), cams.image_size.repeat(len(coded), 1))
        maps = features.maps
        entry_frame = [coded.index(k) for k, _, _ in chunks]
        if entry_frame != list(range(len(coded))):  # frames of > max_instances slots: repeat their maps
            idx = torch.as_tensor(entry_frame)
            maps = tuple(m.unflatten(0, (len(coded), V))[idx].flatten(0, 1) for m in maps)
        E, Pe = len(chunks), max(n for _, _, n in chunks)
        roots = items[0].roots.new_zeros(E, Pe, 3)
        rv = torch.zeros(E, Pe, dtype=torch.bool)
        use_anchors = any(it.anchors is not None for it in items)
        anchors = roots.new_zeros(V, E, Pe, NUM_JOINTS, 3) if use_anchors else None
        for e, (k, s, n) in enumerate(chunks):
            roots[e, :n], rv[e, :n] = items[k].roots[s:s + n], items[k].valid[s:s + n]
            if use_anchors and items[k].anchors is not None:
                anchors[:, e, :n] = items[k].anchors[:, s:s + n]
        layers = self.decoder.forward_batch(cams, maps, roots, rv, anchors=anchors)
        rv = rv.reshape(E * Pe)
        valid = torch.stack([out.triangulated for out in layers]).any(0) & rv[:, None]  # (E*Pe, J)
        # rows of every frame's slots, frame after frame, in slot order
        rows = torch.cat([e * Pe + torch.arange(n) for e, (_, _, n) in enumerate(chunks)])
        sizes = [len(it.roots) for it in items]
        per_frame = [_split_layer(out, rows, sizes) for out in layers]
        valid = valid[rows].split(sizes)
        return [Refinement(per_frame[-1][k].points, valid[k], [lay[k] for lay in per_frame]) if sizes[k] else
                _empty_refinement(items[k].roots) for k in range(len(items))]


class _FrameSlots(NamedTuple):
    """Checked inputs of one frame for :meth:`Stage2Model.refine_batch`."""

    inputs: Stage2Inputs
    roots: torch.Tensor  # (P, 3) cams dtype, zeros where not valid
    valid: torch.Tensor  # (P,) bool
    anchors: torch.Tensor | None  # (V, P, J, 3)


def _empty_refinement(roots: torch.Tensor) -> Refinement:
    return Refinement(roots.new_zeros(0, NUM_JOINTS, 3), torch.zeros(0, NUM_JOINTS, dtype=torch.bool), [])


def _pad_cat(tensors: Sequence[torch.Tensor], dim: int) -> torch.Tensor:
    """Stack tensors of equal shape except along ``dim``, zero-padded there to the largest (new dim 0)."""
    size = max(t.shape[dim] for t in tensors)
    out = tensors[0].new_zeros(len(tensors), *tensors[0].shape[:dim], size, *tensors[0].shape[dim + 1:])
    for i, t in enumerate(tensors):
        out[i].narrow(dim, 0, t.shape[dim]).copy_(t)
    return out


def _split_layer(out: LayerOutput, rows: torch.Tensor, sizes: Sequence[int]) -> list[LayerOutput]:
    """One layer's batched outputs (person dim = padded batch slots) -> per-frame outputs (``rows`` picked)."""
    fields = [(v.index_select(1, rows).split(sizes, dim=1) if name in _VIEW_FIELDS else v[rows].split(sizes))
              for name, v in zip(LayerOutput._fields, out)]
    return [LayerOutput(*vals) for vals in zip(*fields)]


def roots_from_poses(poses: np.ndarray, valid: np.ndarray | None = None,
                     root: int = PANOPTIC15.root) -> tuple[np.ndarray, np.ndarray]:
    """(P, 3) mid-hip roots of (P, 15, 3) poses and (P,) validity.

    The root joint when valid, else the midpoint of the hips when both are valid, else (ours) the
    single-hip estimate from one hip and both shoulders
    (:func:`dispose.assignment.candidates.single_hip_roots`), else invalid.
    """
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (NUM_JOINTS, 3):
        raise DisposeInputError(f"poses must be (P, 15, 3), got {poses.shape}", field="poses",
                                fix="pass Panoptic-15 poses in mm")
    v = np.isfinite(poses).all(-1) if valid is None else (np.asarray(valid, bool) & np.isfinite(poses).all(-1))
    hips = v[:, list(HIP_JOINTS)].all(-1)
    mid = poses[:, list(HIP_JOINTS)].mean(1)
    roots = np.where(v[:, root, None], poses[:, root], np.where(hips[:, None], mid, 0.0))
    ok = v[:, root] | hips
    est, one = single_hip_roots(np.nan_to_num(poses), v, ok, HIP_JOINTS)
    roots[one] = est[one]
    return np.nan_to_num(roots), ok | one


# ----------------------------------------------------------------------------- loading and the refiner

def resolve_stage2_weights(checkpoint: str | Path | None = None, flag: str = "--stage2-checkpoint") -> Path:
    """The weights file of a Stage II checkpoint (file or folder, as :func:`load_stage2`; None = shipped).

    ``flag``: the command-line flag that named ``checkpoint`` (in the error).
    """
    path = Path(checkpoint) if checkpoint is not None else DEFAULT_CHECKPOINT_DIR
    if not path.exists():
        raise DisposeInputError("no such file or folder", file=path, field=flag,
                                fix="check the path: pass a `dispose train stage2` run folder (RUN/stage2 of "
                                    "`train all`) or its model.safetensors")
    if path.is_file() and path.suffix != ".safetensors":
        raise DisposeInputError("not a checkpoint's weights (.safetensors)", file=path, field=flag,
                                fix=f"pass a .safetensors file (with its .yaml config beside it) or a folder holding "
                                    f"{DEFAULT_WEIGHTS_NAME} or model.safetensors (a `dispose train stage2` output)")
    if path.is_file():
        return check_safetensors(path, flag)
    if path.is_dir():
        for name in (DEFAULT_WEIGHTS_NAME, "model.safetensors"):
            if (path / name).is_file():
                return check_safetensors(path / name, flag)
    if path.is_dir() and any((path / n).is_file() for n in ("stage1.safetensors", "stage1.yaml")):
        raise DisposeInputError("this is a Stage I run folder (it holds stage1.safetensors)", file=path, field=flag,
                                fix=_stage1_fix(flag, "a `dispose train stage2` run folder (RUN/stage2 of "
                                                      "`train all`)"))
    raise DisposeInputError("no Stage II weights found", file=path, field=flag,
                            fix=f"pass a .safetensors file (with its .yaml config beside it) or a folder holding "
                                f"{DEFAULT_WEIGHTS_NAME} or model.safetensors (a `dispose train stage2` output)")


def check_not_stage1(cfg_path: Path, flag: str | None = None) -> None:
    """A clear error when a Stage II loader is given a Stage I checkpoint's config (``flag``: the
    command-line flag that named the checkpoint)."""
    try:
        data = read_yaml(cfg_path, mapping=False)
    except DisposeInputError:
        return  # load_config reports it
    data = data.get("model", data) if isinstance(data, dict) else data
    if isinstance(data, dict) and {"denoiser", "diffusion", "hypergraph"} & set(data):
        raise DisposeInputError("this is a Stage I checkpoint (its config has denoiser/diffusion sections)",
                                file=cfg_path, field=flag, fix=_stage1_fix(flag, "a `dispose train stage2` checkpoint"))


def _stage1_fix(flag: str | None, needed: str) -> str:
    """The fix for a Stage I checkpoint given where a Stage II one is read (``flag``: the flag that named it)."""
    if flag == "--checkpoint":  # --method <solver>+stage2: --checkpoint names its Stage II
        return (f"--method <solver>+stage2 has no Stage I: use --method dispose or dispose-stage1 with a Stage I "
                f"checkpoint, or pass {needed}")
    return f"give it to `--checkpoint` or `train stage1 --init`; Stage II needs {needed}"


def check_stage2_checkpoint(checkpoint: str | Path | None = None, flag: str = "--stage2-checkpoint") -> Path:
    """The weights file of a Stage II checkpoint (:func:`resolve_stage2_weights`), with its config beside
    it and not a Stage I one, without building the model; errors name ``flag``."""
    weights = resolve_stage2_weights(checkpoint, flag)
    cfg_path = _config_beside(weights, flag)
    check_not_stage1(cfg_path, flag)
    return weights


def _config_beside(weights: Path, flag: str | None = None) -> Path:
    cfg_path = weights.with_suffix(".yaml")
    if not cfg_path.is_file():
        raise DisposeInputError("the model config is missing beside the weights", file=cfg_path, field=flag,
                                fix="keep the .yaml written with the .safetensors")
    return cfg_path


def load_stage2(checkpoint: str | Path | None = None) -> Stage2Model:
    """Load a Stage II model (eval mode) from ``<weights>.safetensors`` + ``<weights>.yaml``.

    Args:
        checkpoint: a ``.safetensors`` file, or a folder holding ``stage2.safetensors`` (shipped) or
            ``model.safetensors`` (a training run's output folder); default: the shipped checkpoint.
    """
    weights = resolve_stage2_weights(checkpoint)
    cfg_path = _config_beside(weights)
    check_not_stage1(cfg_path)
    model = Stage2Model(load_config(Stage2Config, cfg_path))
    apply_weights(read_safetensors(weights, fix="re-export the checkpoint"), model, strict=True, source=weights,
                  fix="use the .yaml written together with these weights")
    return model.eval()


def with_decoder(cfg: Stage2Config, **overrides) -> Stage2Config:
    """``cfg`` with decoder fields replaced (e.g. ``dropout=0.0`` for tests)."""
    return replace(cfg, decoder=replace(cfg.decoder, **overrides))
