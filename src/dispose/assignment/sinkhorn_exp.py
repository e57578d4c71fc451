"""Exp-domain kernel of the sparse Sinkhorn projection, with a proof of exactness per call.

The log-domain sweep of :mod:`dispose.assignment.sinkhorn` costs ~12 small ATen
calls per view update (max shift, exp, two scatters, log, ...). In the exp domain
one update of view v is

    s = scatter_sum(x, group_v)          # (G + 2,) group masses
    x = x * (t_v / s)[group_v]           # every enforced group now holds mass t_v

i.e. 4 array calls on masses ``x = exp(u)``, run in numpy for float64 CPU tensors
(about 3x less overhead per call than eager ATen) and in torch otherwise. It is
the same map as the log-domain update ``u += t_v - logsumexp_group(u)`` as long as
every mass stays a normal floating-point number, so each call measures the
smallest mass at the start of every sweep and proves, with the bound below, that
no mass left the dtype's safe range; where it cannot, the caller runs the log
domain instead. Realistic scores (the diffusion clips them to +-30) always pass.

Bound: let M bound the masses of the edges in enforced groups before an update
of view v, D_v the largest enforced group of v and t_v^min its smallest target.
Every group mass is <= D_v * M, so no mass drops by more than a factor
t_v^min / (D_v * M), and no rescaled mass exceeds its target t^max. In capacity
mode every live edge lies in an enforced group of every view (M <= t^max after
the first update); in unit mode every edge with a real node is rescaled within
the first sweep (M <= t^max after it); all-dustbin edges of unit mode are never
rescaled. Excluded edges (score -inf, dead) have mass 0 throughout.

Slots: masses are (E' + G + 2,): the E' edges, then a constant tail of G + 2
``floor`` entries, one per group slot, so that every group mass is >= floor (no
division by zero; the ratio t / floor only ever multiplies zeros). Group slot
``G`` collects the edges of unenforced groups (never read); slot ``G + 1`` holds
only its floor entry and has target floor, so its ratio is exactly 1: it is the
slot that unenforced edges (and the tail) read.

The backward pass is written out (log-space chain rule of one update):
``g <- g - p * scatter_sum(g, group_v)[group_v]`` with the group shares
``p = x_after / t_v`` in [0, 1], so it is as stable as the forward.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import torch

# Nats kept between every mass and the dtype's smallest normal number, and between every
# group mass and the largest one, so that rounding never reaches subnormals or overflow.
SAFETY_NATS = 40.0
# Targets above this (a huge dustbin_eps_mass) could make t / floor overflow: kernel disabled.
MAX_TARGET_MASS = 2.0
FLOOR = float(np.finfo(np.float64).tiny)  # the float64 floor mass (smallest normal number)


@dataclass(frozen=True)
class ExpTables:
    """Score-independent tables of the exp-domain kernel of one plan (float64 numpy arrays).

    Slot layout: see the module docstring (T = G + 2 slots, E' = E + F edges).

    Attributes:
        num_inputs: E, the input edges (then F fallback edges).
        scatter: (V, E' + T) int64: an edge's group in view v, or slot G if unenforced;
            tail entry k goes to slot k.
        gather: (V, E' + T) int64: an edge's group, or slot G + 1 if unenforced (and for the tail).
        mass: (V, T) target masses exp(target); slot G 1, slot G + 1 ``FLOOR``.
        inv_mass: (V, T) 1 / target mass for enforced groups, else 0.
        bias: (E',) added to the (zero-padded) scores: the dustbin prior, -inf on dead edges.
        dead: (E,) bool, dead input edges; their output is ``log_zero``.
        any_dead: ``dead.any()``.
        log_zero: output log-score of dead edges (``sinkhorn.LOG_ZERO``).
        log_size: V floats, log of the size of the largest enforced group of each view.
        log_min_target: V floats, smallest log target over the non-empty enforced groups
            of each view (+inf: nothing is rescaled in that view).
        log_max_target: largest log target over all non-empty enforced groups.
        normalises_all_first: every live edge lies in an enforced group of view 0 (capacity mode).
        usable: False if the targets rule the kernel out.
        device: the device of the plan (numpy kernel on "cpu", torch kernel elsewhere).
    """

    num_inputs: int
    scatter: np.ndarray
    gather: np.ndarray
    mass: np.ndarray
    inv_mass: np.ndarray
    bias: np.ndarray
    dead: np.ndarray
    any_dead: bool
    log_zero: float
    log_size: tuple[float, ...]
    log_min_target: tuple[float, ...]
    log_max_target: float
    normalises_all_first: bool
    usable: bool
    device: torch.device

    @cached_property
    def on_device(self) -> _DeviceTables:
        """The tables as torch tensors on ``device`` (built on first use by the torch kernel)."""
        def dev(a: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(a).to(self.device)
        return _DeviceTables(scatter=dev(self.scatter), gather=dev(self.gather), mass=dev(self.mass),
                             inv_mass=dev(self.inv_mass), bias=dev(self.bias), dead=dev(self.dead))


@dataclass(frozen=True)
class _DeviceTables:
    """Torch copies of an :class:`ExpTables`' arrays (same names and shapes)."""

    scatter: torch.Tensor
    gather: torch.Tensor
    mass: torch.Tensor
    inv_mass: torch.Tensor
    bias: torch.Tensor
    dead: torch.Tensor


def build_exp_tables(groups: np.ndarray, num_groups: int, target: np.ndarray, mask: np.ndarray,
                     prior: np.ndarray, dead: np.ndarray, num_inputs: int, device: torch.device,
                     normalises_all_first: bool, log_zero: float) -> ExpTables:
    """Tables from the log-domain plan's host arrays.

    Args:
        groups: (V, E') group id of every edge in every view.
        num_groups: G.
        target: (V, G) float64 log target masses; mask: (V, G) 1 where enforced.
        prior: (E',) dustbin prior; dead: (E',) bool, edges that carry no mass.
        num_inputs: E.
        device: where the torch tables go.
        normalises_all_first, log_zero: see :class:`ExpTables`.
    """
    V, E_all = groups.shape
    G = num_groups
    enforced = mask > 0  # (V, G)
    flat = groups + (np.arange(V) * G)[:, None]  # (V, E') group ids unique over views
    on = enforced.ravel()[flat]  # (V, E')
    scatter = np.empty((V, E_all + G + 2), dtype=np.int64)
    scatter[:, :E_all] = np.where(on, groups, G)
    scatter[:, E_all:] = np.arange(G + 2)
    gather = np.full((V, E_all + G + 2), G + 1, dtype=np.int64)
    np.copyto(gather[:, :E_all], groups, where=on)
    mass = np.empty((V, G + 2))
    np.exp(target, out=mass[:, :G])
    mass[:, G:] = (1.0, FLOOR)
    inv = np.zeros((V, G + 2))
    np.exp(-target, out=inv[:, :G], where=enforced)
    size = np.bincount(flat[on], minlength=V * G).reshape(V, G)
    used = enforced & (size > 0)
    min_t = np.where(used, target, math.inf).min(1, initial=math.inf)  # (V,)
    max_t = float(np.where(used, target, -math.inf).max(initial=-math.inf))
    log_size = np.log(np.maximum(size.max(1, initial=1), 1))
    return ExpTables(num_inputs=num_inputs, scatter=scatter, gather=gather, mass=mass, inv_mass=inv,
                     bias=np.where(dead, -math.inf, prior), dead=dead[:num_inputs],
                     any_dead=bool(dead[:num_inputs].any()), log_zero=log_zero, log_size=tuple(log_size.tolist()),
                     log_min_target=tuple(min_t.tolist()), log_max_target=max_t,
                     normalises_all_first=normalises_all_first, usable=max_t <= math.log(MAX_TARGET_MASS),
                     device=device)


def _numpy_sweeps(h: ExpTables, x: np.ndarray, include: np.ndarray, num_iters: int, keep: bool):
    """The sweeps on masses x (E' + G + 2,); returns (x, sweep-start minima of the included masses, states)."""
    size = h.mass[0].shape[0]
    mins = []
    states = [x] if keep else None
    for _ in range(num_iters):
        mins.append(float(x.min(where=include, initial=math.inf)))
        for idx_s, idx_g, t in zip(h.scatter, h.gather, h.mass):
            x = x * (t / np.bincount(idx_s, x, size)).take(idx_g)
            if keep:
                states.append(x)
    return x, mins, states


def _numpy_backward(h: ExpTables, grad: np.ndarray, states: list[np.ndarray]) -> np.ndarray:
    """Chain rule through the updates that produced ``states[1:]`` (grad: (E' + G + 2,))."""
    size, V = h.mass[0].shape[0], len(h.scatter)
    for k in range(len(states) - 1, 0, -1):  # states[k] = masses after update k - 1
        v = (k - 1) % V
        grad = grad - states[k] * (np.bincount(h.scatter[v], grad, size) * h.inv_mass[v]).take(h.gather[v])
    return grad


class _HostSweeps(torch.autograd.Function):
    """Projected log-scores (E,) of float64 CPU scores (E,) via numpy, and the proof's measurements."""

    @staticmethod
    def forward(ctx, scores, tab: ExpTables, num_iters: int, u0: np.ndarray):
        h, E, E_all = tab, tab.num_inputs, u0.shape[0]
        x = np.empty(E_all + h.mass[0].shape[0])
        np.exp(u0, out=x[:E_all])
        x[E_all:] = FLOOR
        include = np.zeros(x.shape, dtype=bool)
        np.greater(u0, -math.inf, out=include[:E_all])
        x, mins, states = _numpy_sweeps(h, x, include, num_iters, ctx.needs_input_grad[0])
        with np.errstate(divide="ignore"):  # excluded edges: log 0 = -inf
            out = np.log(x[:E])
        if h.any_dead:
            out[h.dead] = tab.log_zero
        if states is not None:
            ctx.states, ctx.tab, ctx.score_dtype = states, tab, scores.dtype
            ctx.excluded = ~include[:E]
        mins = torch.tensor(mins, dtype=torch.float64)
        ctx.mark_non_differentiable(mins)
        return torch.from_numpy(out), mins

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad, _):
        E = ctx.tab.num_inputs
        g = np.zeros(ctx.states[0].shape[0])
        g[:E] = np.where(ctx.tab.dead, 0.0, grad.numpy())  # dead outputs are the constant log_zero
        g = _numpy_backward(ctx.tab, g, ctx.states)
        # excluded (-inf) scores get no gradient (as the log domain's masked_fill)
        return torch.from_numpy(np.where(ctx.excluded, 0.0, g[:E])).to(ctx.score_dtype), None, None, None


class _TorchSweeps(torch.autograd.Function):
    """As :class:`_HostSweeps` with torch ops (any device and dtype), from start log-scores u0 (E',)."""

    @staticmethod
    def forward(ctx, u0, tab: _DeviceTables, num_iters: int):
        tiny = torch.finfo(u0.dtype).tiny
        mass = tab.mass.to(u0.dtype)
        mass[:, -1] = tiny  # the unit slot: its target equals the floor of this dtype
        V, size = mass.shape
        x = torch.cat([u0.exp(), u0.new_full((size,), tiny)])
        excluded = torch.cat([u0 == -math.inf, torch.ones(size, dtype=torch.bool, device=u0.device)])
        keep = ctx.needs_input_grad[0]
        mins, states = [], ([x] if keep else None)
        for _ in range(num_iters):
            mins.append(x.masked_fill(excluded, math.inf).amin())
            for v in range(V):
                s = torch.zeros_like(mass[v]).index_add_(0, tab.scatter[v], x)
                x = x * (mass[v] / s).index_select(0, tab.gather[v])
                if keep:
                    states.append(x)
        if keep:
            ctx.states, ctx.tab, ctx.inv = states, tab, tab.inv_mass.to(u0.dtype)
        mins = torch.stack(mins)
        ctx.mark_non_differentiable(mins)
        return x[: u0.shape[0]].log(), mins

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad, _):
        tab, inv, states = ctx.tab, ctx.inv, ctx.states
        V, size = inv.shape
        g = torch.cat([grad, grad.new_zeros(size)])
        for k in range(len(states) - 1, 0, -1):  # states[k] = masses after update k - 1
            v = (k - 1) % V
            total = torch.zeros_like(inv[v]).index_add_(0, tab.scatter[v], g)
            g = torch.addcmul(g, states[k], (total * inv[v]).index_select(0, tab.gather[v]), value=-1.0)
        return g[: grad.shape[0]], None, None


def exp_domain_projection(tab: ExpTables, log_scores: torch.Tensor, num_iters: int,
                          dtype: torch.dtype, allow_numpy: bool = True) -> torch.Tensor | None:
    """Projected log-scores (E,) in ``dtype`` (dead edges ``tab.log_zero``), or ``None`` if not provably exact.

    Differentiable (first order) in ``log_scores``. Bad scores (NaN, +inf) give ``None``.
    Runs numpy for float64 CPU scores on a CPU plan (if ``allow_numpy``), torch otherwise.
    """
    E, E_all = tab.num_inputs, tab.bias.shape[0]
    if not tab.usable or num_iters == 0 or E_all == 0:
        return None
    if allow_numpy and tab.device.type == "cpu" and dtype == torch.float64 and log_scores.device.type == "cpu":
        u0 = tab.bias.copy()
        u0[:E] += log_scores.detach().to(torch.float64).numpy()  # bfloat16 has no numpy dtype; exact upcast
        log_max0 = float(u0.max())
        if not _start_is_safe(log_max0, dtype, E_all):
            return None
        out, mins = _HostSweeps.apply(log_scores, tab, num_iters, u0)
    else:
        dev = tab.on_device
        u = log_scores.to(dtype).masked_fill(log_scores == -math.inf, -math.inf)  # no gradient to -inf scores
        u0 = torch.cat([u, log_scores.new_zeros(E_all - E, dtype=dtype)]) + dev.bias.to(dtype)
        log_max0 = float(u0.detach().amax())
        if not _start_is_safe(log_max0, dtype, E_all):
            return None
        out, mins = _TorchSweeps.apply(u0, dev, num_iters)
        out = out[:E].masked_fill(dev.dead, tab.log_zero)
    logs = [math.log(c) if c > 0 else (-math.inf if c == 0 else math.nan) for c in mins.tolist()]
    return out if is_provably_exact(tab, log_max0, logs, dtype) else None


def _start_is_safe(log_max0: float, dtype: torch.dtype, num_edges: int) -> bool:
    """No start mass (nor a sum of E' of them) comes near overflow; False on NaN."""
    info = torch.finfo(dtype)
    return log_max0 + math.log(max(num_edges, 1)) <= math.log(info.max) - SAFETY_NATS


def is_provably_exact(tab: ExpTables, log_max0: float, log_sweep_mins: list[float], dtype: torch.dtype) -> bool:
    """The bound of the module docstring: did every mass stay inside the dtype's safe range?

    Args:
        log_max0: log of the largest start mass.
        log_sweep_mins: log of the smallest non-excluded mass at the start of every sweep.
    """
    log_floor = math.log(torch.finfo(dtype).tiny) + SAFETY_NATS
    log_t_max = max(tab.log_max_target, 0.0)
    for k, start in enumerate(log_sweep_mins):
        low = start
        for v, (log_d, log_t) in enumerate(zip(tab.log_size, tab.log_min_target)):
            if log_t == math.inf:  # no enforced group with edges in this view: nothing is rescaled
                continue
            first = k == 0 and (v == 0 or not tab.normalises_all_first)
            log_m = max(log_max0, log_t_max) if first else log_t_max
            low -= max(0.0, log_d + log_m - log_t)
        if not low >= log_floor:
            return False
    return True
