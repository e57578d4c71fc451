"""Geometric hyperedge cue ``z_e`` in [0, 1] (release: ``src/models/assignment/edge_cues.py``).

For a multi-view hyperedge with weighted mean squared reprojection error
``d_geom`` (px^2)::

    z_e = exp(-lam * d_geom / nu),   nu = max(1, (m_eff - 1) ** (V - 1))

where ``m_eff`` is the number of the edge's views with positive weight and ``V``
is the number of cameras of the *rig* (not the edge size), so edges spanning
more views are strongly favoured. Single-view edges get a fixed prior.

>>> import torch
>>> z = geometric_cue(torch.tensor([100.0, 100.0]), torch.tensor([2, 3]), num_views=5)
>>> [round(float(x), 2) for x in z]
[0.37, 0.94]
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from dispose.checks import Range, check_integer, check_real
from dispose.errors import DisposeInputError



@dataclass(frozen=True)
class CueConfig:
    """Constants of the geometric cue."""

    lam: float = 0.01  # release: GeometricHyperedgeCue lambda (per px^2)
    singleton_cue: float = 0.3  # release: edge_cues.py, fixed prior of single-view edges

    def __post_init__(self) -> None:
        check_lam(self.lam)
        check_real(self.singleton_cue, "singleton_cue", Range(0.0, 1.0), "use the release's 0.3")


def check_lam(lam: object) -> None:
    """Refuse a decay that is not finite and > 0 (lam < 0 gives cues > 1 up to inf, lam = 0 NaN at d = inf)."""
    check_real(lam, "lam", Range(0.0, low_open=True), "use the release's 0.01 per px^2")


def cue_normalizer(m_eff: torch.Tensor, num_views: int) -> torch.Tensor:
    """``nu = max(1, (m_eff - 1) ** (V - 1))`` as float64, (E,) from (E,) view counts."""
    base = (m_eff.to(torch.float64) - 1).clamp(min=0)
    return torch.pow(base, float(num_views - 1)).clamp(min=1.0)


def geometric_cue(d_geom: torch.Tensor, m_eff: torch.Tensor, num_views: int, lam: float = CueConfig.lam
                  ) -> torch.Tensor:
    """Cue of multi-view edges.

    Args:
        d_geom: (E,) weighted mean squared reprojection error, px^2 (``inf`` gives 0).
        m_eff: (E,) number of views with positive weight.
        num_views: V, the number of cameras of the rig.
        lam: decay per px^2.

    Returns:
        (E,) cue in [0, 1], in the dtype of ``d_geom``.

    Raises:
        DisposeInputError: for a NaN or negative ``d_geom``, or a ``lam`` that is not finite and > 0.
    """
    check_lam(lam)
    check_integer(num_views, "num_views", 1, None, "pass the number of cameras of the rig")
    if not bool((d_geom >= 0).all()):  # one vectorised test: False for NaN too
        raise DisposeInputError("d_geom holds a NaN or negative squared error", field="d_geom",
                                fix="pass mean squared reprojection errors >= 0 (inf for none)")
    nu = cue_normalizer(m_eff, num_views)
    z = torch.exp(-lam * d_geom.to(torch.float64) / nu)
    return z.to(d_geom.dtype)


def edge_cues(d_geom: torch.Tensor, m_eff: torch.Tensor, num_real: torch.Tensor, num_views: int,
              cfg: CueConfig = CueConfig()) -> torch.Tensor:
    """Cue of every edge: :func:`geometric_cue` for multi-view edges, ``cfg.singleton_cue`` for single-view ones.

    Args:
        d_geom: (E,) px^2; m_eff: (E,) views with positive weight; num_real: (E,) non-dustbin entries.
        num_views: V of the rig.
    """
    z = geometric_cue(d_geom, m_eff, num_views, cfg.lam)
    return torch.where(num_real <= 1, torch.full_like(z, cfg.singleton_cue), z)
