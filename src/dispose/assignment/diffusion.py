"""Projected polystochastic diffusion on hyperedge log-masses (paper Sec. 3.1 and Alg. 1).

State: u (E,) log-masses of the hyperedges of B frames (``EdgeSupport``), and the
mass x = exp(Pi_S(u)) on the Sinkhorn manifold. The embedding phi is
``u = clip(log(max(x, log_eps)), +-clip)`` (release ``embed_x_to_u``), computed in
log space from the projection's log output.

Release vs paper (``DiffusionConfig``; default = release):

- start: ``"zeros"`` (release, u = 0 for every edge) or ``"gaussian"`` (paper, u_T ~ N(0, I));
- ``eta``: 0 gives deterministic DDIM (release); > 0 adds sigma_t noise (paper eq. 7);
- ``gt_target``: ``"release"`` (log of Sinkhorn(+-5 logits), 4 sweeps) or ``"paper"`` (log X*);
- ``loss_mode``: ``"release"`` (0.5 MSE(x) + 0.25 MSE(u) on the projected prediction) or
  ``"paper"`` (one L2 on the raw prediction u_hat_0 vs u*).

Sinkhorn sweep counts come from :class:`SinkhornConfig`: ``num_iters`` (4) for the GT
encoding and the final projection, ``num_iters_step`` (2) for everything else.
Time t is an integer in [0, T-1]; the denoiser gets x_t as float32 (release casts the
Sinkhorn output to float32) and returns raw log-masses u_hat_0 (E,).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, NamedTuple

import numpy as np
import torch

from dispose.assignment.sinkhorn import EdgeSupport, SinkhornConfig, SinkhornPlan, build_plan, run_sinkhorn
from dispose.checks import Range, check_choice, check_integer, check_real, is_integer
from dispose.precision import PRECISIONS
from dispose.errors import DisposeInputError, ShapeError

START_MODES = ("zeros", "gaussian")
GT_TARGETS = ("release", "paper")
LOSS_MODES = ("release", "paper")

# denoise_fn(x_t (E,) float32 mass, t: int or (B,) long) -> raw u_hat_0 (E,)
DenoiseFn = Callable[[torch.Tensor, "int | torch.Tensor"], torch.Tensor]


@dataclass(frozen=True)
class DiffusionConfig:
    """Schedule, sampler and loss settings of Stage I (release values by default)."""

    num_train_steps: int = 1000  # release sampler.py: T
    schedule_s: float = 0.008  # release: cosine offset s (Nichol & Dhariwal)
    alpha_bar_min: float = 1e-4  # release: alpha_bar clamped to [1e-4, 1]
    sampling_steps: int = 10  # release: 10 DDIM steps
    eta: float = 0.0  # release: deterministic DDIM; paper eq. 7: sigma_t > 0
    start: str = "zeros"  # release: u_T = 0; paper Alg. 1: "gaussian"
    self_correction: bool = True  # paper Alg. 1 and release: project u_hat_0 before eps_hat
    clip: float = 30.0  # release: u and raw denoiser outputs clipped to +-30
    log_eps: float = 1e-12  # release: u = log(max(x, 1e-12))
    alpha_bar_floor: float = 1e-8  # release: alpha_bar_t clamped >= 1e-8 in eps_hat
    gt_logit_scale: float = 5.0  # release: _E0_LOGIT_SCALE
    gt_target: str = "release"  # release: log Sinkhorn(+-5); paper: log X*
    loss_mode: str = "release"  # release: X_Loss + U_Loss; paper: one L2 on u_hat_0
    x_loss_weight: float = 0.5  # release configs/model/Pose.yaml X_Loss
    u_loss_weight: float = 0.25  # release configs/model/Pose.yaml U_Loss
    min_train_t: int = 1  # release: t ~ U{1, ..., T-1}
    # ours: dtype of the denoiser's sampling calls, "float32" or opt-in "bfloat16" (dispose.precision;
    # faster on CPUs with avx512_bf16; docs/benchmarks.md); projections and updates stay float64
    sampling_precision: str = "float32"

    def __post_init__(self) -> None:
        for name, value, options in (("start", self.start, START_MODES), ("gt_target", self.gt_target, GT_TARGETS),
                                     ("loss_mode", self.loss_mode, LOSS_MODES),
                                     ("sampling_precision", self.sampling_precision, PRECISIONS)):
            check_choice(value, options, name, "value")
        check_schedule(self.num_train_steps, self.schedule_s, self.alpha_bar_min,
                       ("num_train_steps", "schedule_s", "alpha_bar_min"))
        check_integer(self.sampling_steps, "sampling_steps", 1, None, "use the release's 10")
        check_integer(self.min_train_t, "min_train_t", 0, self.num_train_steps - 1,
                       f"use the release's 1 (t is drawn from min_train_t..{self.num_train_steps - 1})")
        for name, valid, fix in _REAL_FIELDS:
            check_real(getattr(self, name), name, valid, fix)

    @classmethod
    def paper(cls, eta: float = 1.0) -> "DiffusionConfig":
        """Paper settings: Gaussian start, stochastic DDIM, binary GT target, single L2 loss."""
        return cls(start="gaussian", eta=eta, gt_target="paper", loss_mode="paper")


# ours: the valid ranges of DiffusionConfig's real fields (name, range, fix). clip 0 or log_eps >= 1 make
# every mass uniform; alpha_bar_floor guards 1 / sqrt(1 - ab_t) (release: 1e-8); gt_logit_scale <= 0 inverts
# or flattens the GT target
_REAL_FIELDS = (
    ("eta", Range(0.0, 1.0), "use 0 (release, deterministic DDIM) to 1 (paper)"),
    ("clip", Range(0.0, low_open=True), "use the release's 30"),
    ("log_eps", Range(0.0, 1.0, low_open=True, high_open=True), "use the release's 1e-12"),
    ("alpha_bar_floor", Range(0.0, 1.0, low_open=True, high_open=True), "use the release's 1e-8"),
    ("gt_logit_scale", Range(0.0, low_open=True), "use the release's 5"),
    ("x_loss_weight", Range(0.0), "use the release's 0.5"),
    ("u_loss_weight", Range(0.0), "use the release's 0.25"),
)
_SCHEDULE_S = Range(0.0)  # ours: s <= -1 gives NaN, s < 0 an alpha_bar above 1 (clamped) for the first steps
_ALPHA_BAR_MIN = Range(0.0, 1.0, high_open=True)  # ours: 1 would leave no noise at any step


def check_schedule(T: object, s: object, alpha_bar_min: object,
                   names: tuple[str, str, str] = ("T", "s", "alpha_bar_min")) -> None:
    """Refuse a cosine schedule that is not one: T an integer >= 2 (t / (T - 1) is 0 / 0 at T = 1),
    s finite >= 0 (s <= -1 gives NaN; s < 0 a non-monotone alpha_bar), 0 <= alpha_bar_min < 1."""
    check_integer(T, names[0], 2, None, "use the release's 1000 steps")
    check_real(s, names[1], _SCHEDULE_S, "use the release's 0.008")
    check_real(alpha_bar_min, names[2], _ALPHA_BAR_MIN, "use the release's 1e-4")


class GTAssignment(NamedTuple):
    """Ground-truth assignment of the support: mass x0 (E,) and log-mass u0 (E,), float64."""

    x0: torch.Tensor
    u0: torch.Tensor


class SampleResult(NamedTuple):
    """Sampler output: x0 (E,) mass, u0 (E,) log-mass, float64; ``trajectory``: the masses
    x_t (E,) after every step (first = start state) when requested, else None."""

    x0: torch.Tensor
    u0: torch.Tensor
    trajectory: tuple[torch.Tensor, ...] | None


def cosine_alpha_bar(T: int, s: float = 0.008, alpha_bar_min: float = 1e-4) -> torch.Tensor:
    """Cosine schedule defined directly on alpha_bar, (T,) float64 for t = 0..T-1.

    alpha_bar(t) = f(t) / f(0), f(t) = cos^2(((t / (T-1)) + s) / (1 + s) * pi/2), clamped to [min, 1].
    Needs T >= 2, s >= 0 and 0 <= alpha_bar_min < 1 (:func:`check_schedule`).
    """
    check_schedule(T, s, alpha_bar_min)
    t = torch.arange(T, dtype=torch.float64) / (T - 1)
    f = torch.cos((t + s) / (1 + s) * math.pi / 2) ** 2
    return (f / f[0]).clamp(alpha_bar_min, 1.0)


def time_grid(cfg: DiffusionConfig = DiffusionConfig()) -> tuple[int, ...]:
    """Descending sampling times, e.g. (999, 899, ..., 100, 0): ``sampling_steps`` (t, t') pairs.

    linspace(0, T-1, steps+1) rounded half-to-even (499.5 -> 500), de-duplicated, forced to
    contain 0 and T-1, reversed (release).
    """
    last = cfg.num_train_steps - 1
    ts = set(np.round(np.linspace(0, last, cfg.sampling_steps + 1)).astype(int).tolist()) | {0, last}
    return tuple(sorted(ts, reverse=True))


def embed(log_mass: torch.Tensor, cfg: DiffusionConfig = DiffusionConfig()) -> torch.Tensor:
    """phi: projected log-masses (E,) -> u = clip(log(max(x, log_eps)), +-clip), computed in log space."""
    return log_mass.clamp(min=math.log(cfg.log_eps)).clamp(-cfg.clip, cfg.clip)


def step_projection(support: EdgeSupport, sinkhorn_cfg: SinkhornConfig = SinkhornConfig(),
                    num_iters: int | None = None) -> Callable[[torch.Tensor], torch.Tensor]:
    """A projection scores (E,) -> projected log-masses (E,) float64 (``num_iters_step`` sweeps by default)."""
    plan = build_plan(support, sinkhorn_cfg)
    iters = sinkhorn_cfg.num_iters_step if num_iters is None else num_iters
    return lambda scores: run_sinkhorn(plan, scores, iters)


def encode_gt_assignment(positive_mask: torch.Tensor, support: EdgeSupport, cfg: DiffusionConfig = DiffusionConfig(),
                         sinkhorn_cfg: SinkhornConfig = SinkhornConfig()) -> GTAssignment:
    """Ground-truth assignment from the edges matching a (pseudo-)GT correspondence.

    Args:
        positive_mask: (E,) bool, True for GT hyperedges.
        support: the E edges.

    Returns:
        release: x0 = Sinkhorn(+-gt_logit_scale, ``num_iters`` sweeps), u0 = embed(log x0);
        paper: x0 = positive_mask (0/1), u0 = clip(log(max(x0, log_eps))).
    """
    if positive_mask.shape != (support.num_edges,):
        raise DisposeInputError(f"positive_mask must have shape ({support.num_edges},), got "
                                f"{tuple(positive_mask.shape)}", field="positive_mask", fix="one flag per hyperedge")
    pos = positive_mask.bool()
    if cfg.gt_target == "paper":
        x0 = pos.to(torch.float64)
        return GTAssignment(x0, embed(torch.log(x0), cfg))
    scale = cfg.gt_logit_scale
    logits = torch.where(pos, scale, -scale).to(torch.float64)
    log_x0 = run_sinkhorn(build_plan(support, sinkhorn_cfg), logits, sinkhorn_cfg.num_iters)
    return GTAssignment(log_x0.exp(), embed(log_x0, cfg))


def _per_edge(values: torch.Tensor, t: int | torch.Tensor, edge_batch: torch.Tensor) -> torch.Tensor:
    """Schedule ``values`` (T,) at t (int or (B,)) -> (E,) per edge."""
    if isinstance(t, torch.Tensor) and t.dim() > 0:
        return values.to(edge_batch.device)[t.long().to(edge_batch.device)][edge_batch]
    return values[int(t)].to(edge_batch.device).expand(edge_batch.shape[0])


def check_edge_vector(x: object, num_edges: int, name: str) -> None:
    """Refuse ``x`` unless it is an (E,) tensor (no silent broadcasting of (E, 1) or (1,) against (E,))."""
    if not isinstance(x, torch.Tensor) or x.shape != (num_edges,):
        raise ShapeError(f"{name} must have shape ({num_edges},), got {_shape_of(x)}", field=name,
                         fix="one value per hyperedge")


def check_timesteps(t: object, num_train_steps: int, num_frames: int | None = None,
                    edge_batch: torch.Tensor | None = None) -> None:
    """Refuse a time that is not an integer in [0, T): an int (or 0-d integer tensor) shared by all frames,
    or a (B,) integer tensor, one per frame (B = ``num_frames`` when given, else at least every frame of
    ``edge_batch``). Negative t would silently index from the end, float t be truncated."""
    fix = f"pass an int or a (B,) long tensor of times in 0..{num_train_steps - 1}"
    if isinstance(t, torch.Tensor):
        if t.is_floating_point() or t.is_complex() or t.dtype == torch.bool:
            raise DisposeInputError(f"t must hold integer times, got a {t.dtype} tensor", field="t", fix=fix)
        if t.dim() > 1:
            raise ShapeError(f"t must be an int or a (B,) tensor, got shape {tuple(t.shape)}", field="t", fix=fix)
        if t.dim() == 1:
            if num_frames is not None and t.shape[0] != num_frames:
                raise ShapeError(f"t has {t.shape[0]} times for {num_frames} frames", field="t",
                                 fix="one time per frame")
            if edge_batch is not None and edge_batch.numel() and t.shape[0] <= int(edge_batch.max()):
                raise ShapeError(f"t has {t.shape[0]} times but the edges lie in {int(edge_batch.max()) + 1} frames",
                                 field="t", fix="one time per frame")
        low, high = (int(t.min()), int(t.max())) if t.numel() else (0, 0)
    elif is_integer(t):
        low = high = int(t)
    else:
        raise DisposeInputError(f"t must be an integer time, got {t!r}", field="t", fix=fix)
    if low < 0 or high >= num_train_steps:
        raise DisposeInputError(f"t must lie in 0..{num_train_steps - 1}, got {low if low < 0 else high}",
                                field="t", fix=fix)


def q_sample(u0: torch.Tensor, t: int | torch.Tensor, noise: torch.Tensor, edge_batch: torch.Tensor,
             cfg: DiffusionConfig = DiffusionConfig(), *, num_frames: int | None = None) -> torch.Tensor:
    """One-shot forward noising u_t = sqrt(ab_t) u0 + sqrt(1 - ab_t) noise, (E,).

    Args:
        u0: (E,) clean log-masses. noise: (E,) standard normal.
        t: an int or (B,) integer tensor, one time per frame, in 0..T-1. edge_batch: (E,) frame of each edge.
        num_frames: B, to check the length of a (B,) ``t`` (else it must cover every frame of ``edge_batch``).
    """
    E = edge_batch.shape[0]
    check_edge_vector(u0, E, "u0")
    check_edge_vector(noise, E, "noise")
    check_timesteps(t, cfg.num_train_steps, num_frames, edge_batch)
    ab = _per_edge(cosine_alpha_bar(cfg.num_train_steps, cfg.schedule_s, cfg.alpha_bar_min), t, edge_batch)
    return ab.sqrt() * u0.to(torch.float64) + (1 - ab).sqrt() * noise.to(torch.float64)


def sample_train_timesteps(num_frames: int, cfg: DiffusionConfig = DiffusionConfig(),
                           generator: torch.Generator | None = None) -> torch.Tensor:
    """(B,) long, one t per frame uniform in {min_train_t, ..., T-1} (release)."""
    return torch.randint(cfg.min_train_t, cfg.num_train_steps, (num_frames,), generator=generator)


def corrupt(u0: torch.Tensor, t: int | torch.Tensor, support: EdgeSupport, cfg: DiffusionConfig = DiffusionConfig(),
            sinkhorn_cfg: SinkhornConfig = SinkhornConfig(), noise: torch.Tensor | None = None,
            generator: torch.Generator | None = None) -> torch.Tensor:
    """Training corruption: x_t = exp(Pi_S(q_sample(u0, t))) (E,) float64, ``num_iters_step`` sweeps.

    ``u0`` (E,) and ``noise`` (E,) (drawn from ``generator`` when None); ``t`` as :func:`q_sample`, one per frame."""
    check_edge_vector(u0, support.num_edges, "u0")
    if noise is None:
        noise = torch.randn(u0.shape, generator=generator, dtype=torch.float64, device=u0.device)
    u_t = q_sample(u0, t, noise, support.edge_batch, cfg, num_frames=support.num_frames)
    return step_projection(support, sinkhorn_cfg)(u_t).exp()


def ddim_update(u: torch.Tensor, u_hat: torch.Tensor, alpha_bar_t: torch.Tensor, alpha_bar_next: torch.Tensor,
                eta: float, alpha_bar_floor: float) -> tuple[torch.Tensor, torch.Tensor]:
    """One DDIM update in log-mass space: the mean of u_{t_next} and its noise scale sigma.

    ``u`` (E,) the current state, ``u_hat`` (E,) the predicted clean state; with
    ``eps_hat = (u - sqrt(ab_t) u_hat) / sqrt(1 - ab_t)`` (ab_t floored at ``alpha_bar_floor``),
    ``sigma = eta sqrt((1 - ab_next) / (1 - ab_t) (1 - ab_t / ab_next))`` and
    ``mean = sqrt(ab_next) u_hat + sqrt(1 - ab_next - sigma^2) eps_hat``; eta = 0 is deterministic.
    Both ``1 - ab_t`` are floored at ``alpha_bar_floor`` (so ab_t = ab_next = 1 gives sigma = 0, not 0 / 0).
    """
    ab_t = alpha_bar_t.clamp(min=alpha_bar_floor)
    one_minus = (1 - ab_t).clamp(min=alpha_bar_floor)
    eps_hat = (u - ab_t.sqrt() * u_hat) / one_minus.sqrt()
    sigma = eta * ((1 - alpha_bar_next) / one_minus * (1 - ab_t / alpha_bar_next)).clamp(min=0).sqrt()
    return alpha_bar_next.sqrt() * u_hat + (1 - alpha_bar_next - sigma ** 2).clamp(min=0).sqrt() * eps_hat, sigma


@torch.no_grad()
def ddim_sample(denoise_fn: DenoiseFn, support: EdgeSupport, cfg: DiffusionConfig = DiffusionConfig(),
                generator: torch.Generator | None = None, *, sinkhorn_cfg: SinkhornConfig = SinkhornConfig(),
                return_trajectory: bool = False) -> SampleResult:
    """Projected DDIM sampling (paper Alg. 1; release ``sample``), one call of ``denoise_fn`` per step.

    Each step t -> t': u_hat = clip(f(x_t, t)); self-correction u_hat = embed(Pi(u_hat));
    eps = (u_t - sqrt(ab_t) u_hat) / sqrt(1 - ab_t);
    u_t' = sqrt(ab_t') u_hat + sqrt(1 - ab_t' - sigma^2) eps + sigma z; u_t' = embed(Pi(u_t')).
    Finally x0 = exp(Pi(u_0)) with ``num_iters`` sweeps. Runs under ``torch.no_grad()``
    (as the release: no gradient flows through sampling).

    Args:
        denoise_fn: (x_t (E,) float32, t int) -> raw u_hat_0 (E,), any callable.
        support: the hyperedges of B frames (all frames share t).
        generator: for the Gaussian start and sigma_t noise (unused when deterministic).
        sinkhorn_cfg: the projection's settings. return_trajectory: keep every x_t.

    Returns:
        :class:`SampleResult`.
    """
    plan: SinkhornPlan = build_plan(support, sinkhorn_cfg)
    step_iters = sinkhorn_cfg.num_iters_step
    E = support.num_edges
    device = support.edges.device
    alpha_bar = cosine_alpha_bar(cfg.num_train_steps, cfg.schedule_s, cfg.alpha_bar_min).to(device)

    def noise() -> torch.Tensor:
        return torch.randn(E, generator=generator, dtype=torch.float64, device=device)

    u = noise() if cfg.start == "gaussian" else torch.zeros(E, dtype=torch.float64, device=device)
    log_x = run_sinkhorn(plan, u, step_iters)
    u = embed(log_x, cfg)
    trajectory = [log_x.exp()] if return_trajectory else None
    grid = time_grid(cfg)
    for t, t_next in zip(grid[:-1], grid[1:]):
        raw = denoise_fn(log_x.exp().float(), t)
        if raw.shape != (E,):
            raise DisposeInputError(f"the denoiser returned shape {tuple(raw.shape)}, expected ({E},)",
                                    field="denoise_fn", fix="return one raw log-mass per hyperedge")
        u_hat = raw.to(torch.float64).clamp(-cfg.clip, cfg.clip)  # +-inf clip; NaN is rejected by the projection
        if cfg.self_correction:
            u_hat = embed(run_sinkhorn(plan, u_hat, step_iters), cfg)
        u_next, sigma = ddim_update(u, u_hat, alpha_bar[t], alpha_bar[t_next], cfg.eta, cfg.alpha_bar_floor)
        if cfg.eta > 0:
            u_next = u_next + sigma * noise()
        log_x = run_sinkhorn(plan, u_next, step_iters)
        u = embed(log_x, cfg)
        if trajectory is not None:
            trajectory.append(log_x.exp())
    log_x0 = run_sinkhorn(plan, u, sinkhorn_cfg.num_iters)
    return SampleResult(log_x0.exp(), embed(log_x0, cfg), None if trajectory is None else tuple(trajectory))


def diffusion_loss(pred_u0_raw: torch.Tensor, x0: torch.Tensor, u0: torch.Tensor,
                   projection: Callable[[torch.Tensor], torch.Tensor],
                   cfg: DiffusionConfig = DiffusionConfig()) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Stage I assignment loss, a plain mean over all edges of the batch.

    Args:
        pred_u0_raw: (E,) raw denoiser output (clipped to +-clip here).
        x0, u0: (E,) GT mass and log-mass (:func:`encode_gt_assignment`).
        projection: scores (E,) -> projected log-masses (E,), e.g. :func:`step_projection`.

    Returns:
        (total, parts) with parts keys ``"x_loss"`` and ``"u_loss"`` (weighted, detached).
        release: x_loss = 0.5 MSE(exp(Pi(u_hat)), x0), u_loss = 0.25 MSE(embed(Pi(u_hat)), u0);
        paper: x_loss = 0, u_loss = MSE(u_hat, u0) on the raw (clipped) prediction.
    """
    if not isinstance(pred_u0_raw, torch.Tensor) or pred_u0_raw.dim() != 1:
        raise ShapeError(f"pred_u0_raw must be an (E,) tensor, got {_shape_of(pred_u0_raw)}", field="pred_u0_raw",
                         fix="one raw log-mass per hyperedge")
    check_edge_vector(x0, pred_u0_raw.shape[0], "x0")
    check_edge_vector(u0, pred_u0_raw.shape[0], "u0")
    u_hat = pred_u0_raw.clamp(-cfg.clip, cfg.clip)
    count = max(int(u_hat.numel()), 1)  # an empty batch gives a zero loss, not NaN
    if cfg.loss_mode == "paper":
        u_loss = ((u_hat.to(torch.float64) - u0.to(torch.float64)) ** 2).sum() / count
        x_loss = torch.zeros_like(u_loss)
    else:
        log_x = projection(u_hat)
        x_loss = cfg.x_loss_weight * ((log_x.exp() - x0.to(log_x.dtype)) ** 2).sum() / count
        u_loss = cfg.u_loss_weight * ((embed(log_x, cfg) - u0.to(log_x.dtype)) ** 2).sum() / count
    total = (x_loss + u_loss).to(pred_u0_raw.dtype)
    return total, {"x_loss": x_loss.detach(), "u_loss": u_loss.detach()}


def _shape_of(x: object) -> object:
    return tuple(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__
