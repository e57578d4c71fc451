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

Configuration: :mod:`dispose.assignment.config`; inputs: :mod:`dispose.assignment.inputs`.
Inference (:meth:`Stage1Model.associate`): frames are prepared
(:func:`prepare_frames`: candidates + hypergraphs, one pass per rig), collated into one flat edge list with
``edge_batch`` (:func:`collate`), node features are computed once, the
:class:`HypergraphLayout`, the denoiser's static cache (:meth:`HypergraphDenoiser.precompute`)
and the Sinkhorn plan are built once and reused by the 10 denoiser calls and the 22
projections of :func:`ddim_sample`, then every frame is decoded
greedily (:func:`decode_roots`). Everything runs under ``torch.inference_mode``; no
Python loop runs over edges or nodes (loops run over frames and views only).
"""
from __future__ import annotations

import functools
import time
from typing import NamedTuple, Sequence

import torch
from torch import nn

from dispose.assignment.config import DetectionNodeConfig, Stage1Config  # noqa: F401 (re-exported)
from dispose.assignment.decode import RootDecoding, decode_roots
from dispose.assignment.denoiser_split import make_denoiser
from dispose.assignment.diffusion import cosine_alpha_bar, ddim_sample
from dispose.assignment.inputs import (  # noqa: F401 (re-exported)
    FrameGraph,
    PreparedFrame,
    Stage1Batch,
    collate,
    prepare_frame,
    prepare_frames,
    render_canvas,
)
from dispose.assignment.node_features import NodeFeatureEncoder
from dispose.assignment.types import DUSTBIN, Association
from dispose.data.frames import Frame
from dispose.errors import DisposeInputError
from dispose.precision import call_in_precision, cast_floating, cast_state, precision_dtype, warn_if_emulated

METHOD_NAME = "dispose-stage1"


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


def check_batch_size(batch_size: int) -> int:
    """``batch_size`` as an int >= 1 (frames per denoising batch), else a :class:`DisposeInputError`."""
    if int(batch_size) != batch_size or batch_size < 1:
        raise DisposeInputError(f"batch_size must be a whole number >= 1, got {batch_size}", field="batch_size",
                                fix="pass 1 or more frames per batch (default 32)")
    return int(batch_size)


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
        # (x_t, t)-independent part, once, in float32 (it takes the logit of cues near 1)
        cache = self.denoiser.precompute(feat, batch.layout, batch.cue)
        dtype = precision_dtype(self.cfg.diffusion.sampling_precision, "diffusion.sampling_precision")
        denoiser, alpha_bar = self.denoiser, self.alpha_bar
        if dtype != torch.float32:  # opt-in: the step calls in bfloat16 (module untouched)
            warn_if_emulated(dtype, feat.device)
            state, cache, alpha_bar = cast_state(self.denoiser, dtype), cast_floating(cache, dtype), alpha_bar.to(dtype)
            denoiser = functools.partial(call_in_precision, self.denoiser, state)
        spent = [time.perf_counter() - t1]

        def denoise_fn(x_t: torch.Tensor, t: int) -> torch.Tensor:
            s = time.perf_counter()
            tt = torch.full((batch.num_frames,), int(t), dtype=torch.long)
            out = denoiser(None, None, x_t.to(dtype), None, tt, alpha_bar_t=alpha_bar[tt], cache=cache).float()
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
            out = self.decode_batch(frames, batch, x0)
            if timing is not None:
                timing.seconds["decode"] += time.perf_counter() - t1
                timing.frames += len(frames)
            return out
        finally:
            self.train(was_training)

    def decode_batch(self, frames: Sequence[PreparedFrame], batch: Stage1Batch, x0: torch.Tensor
                     ) -> list[Stage1Output]:
        """Greedy rounding of each frame's slice of a batch's sampled masses ``x0`` (E,) (``batch``: the
        frames' collated graphs, for the edge offsets)."""
        out = []
        for b, f in enumerate(frames):
            x0_b = x0[batch.edge_offsets[b]: batch.edge_offsets[b + 1]]
            dec = decode_roots(f.hypergraph, x0_b, f.cameras, self.cfg.decode)
            assoc = Association(edges=nodes_to_detections(dec.edges, f.det_index), scores=dec.scores.double(),
                                method=METHOD_NAME)
            out.append(Stage1Output(dec, assoc, x0_b))
        return out

    def associate(self, frames: Sequence[Frame], batch_size: int = 32,
                  timing: Stage1Timing | None = None) -> list[Stage1Output]:
        """Stage I on frames, ``batch_size`` frames per denoising batch.

        Returns one :class:`Stage1Output` per frame: ``decoding`` (node indices, triangulated
        roots (P, 3) mm, scores) and ``association`` (P, V) over the views' detection rows.
        """
        batch_size = check_batch_size(batch_size)
        out: list[Stage1Output] = []
        for s in range(0, len(frames), batch_size):
            t0 = time.perf_counter()
            prepared = prepare_frames(frames[s: s + batch_size], self.cfg)
            if timing is not None:
                timing.seconds["graph"] += time.perf_counter() - t0
            out += self.associate_prepared(prepared, timing)
        return out
