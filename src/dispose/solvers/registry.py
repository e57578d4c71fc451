"""The training-free association solvers by name: ``make_solver(name) -> solve(cams, views) -> Association``."""
from __future__ import annotations

from typing import Callable

from dispose.data.frames import ViewDetections
from dispose.errors import DisposeInputError
from dispose.geometry import Cameras
from dispose.assignment.types import Association
from dispose.solvers.compose import ComposeConfig, solve_compose
from dispose.solvers.mvpose import MvPoseConfig, solve_mvpose

Solver = Callable[[Cameras, tuple[ViewDetections, ...]], Association]
SOLVER_NAMES = ("compose", "mvpose", "triangulate")


def solver_config(name: str, mvpose: MvPoseConfig = MvPoseConfig(),
                  compose: ComposeConfig = ComposeConfig()) -> MvPoseConfig | ComposeConfig:
    """The config the solver ``name`` runs with (``triangulate`` = COMPOSE forced to its greedy cover)."""
    if name == "mvpose":
        return mvpose
    if name in ("compose", "triangulate"):
        return compose if name == "compose" else ComposeConfig(force_greedy=True)
    raise DisposeInputError(f"unknown solver '{name}'", field="--solver", fix=f"use one of {list(SOLVER_NAMES)}")


def make_solver(name: str, mvpose: MvPoseConfig = MvPoseConfig(), compose: ComposeConfig = ComposeConfig()) -> Solver:
    """``compose`` (exact cover, HiGHS), ``mvpose`` (low-rank matching) or ``triangulate`` (greedy cover)."""
    cfg = solver_config(name, mvpose, compose)
    if name == "mvpose":
        return lambda cams, views: solve_mvpose(cams, views, cfg)
    return lambda cams, views: solve_compose(cams, views, cfg)
