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


def make_solver(name: str, mvpose: MvPoseConfig = MvPoseConfig(), compose: ComposeConfig = ComposeConfig()) -> Solver:
    """``compose`` (exact cover, HiGHS), ``mvpose`` (low-rank matching) or ``triangulate`` (greedy cover)."""
    if name == "mvpose":
        return lambda cams, views: solve_mvpose(cams, views, mvpose)
    if name in ("compose", "triangulate"):
        ccfg = compose if name == "compose" else ComposeConfig(force_greedy=True)
        return lambda cams, views: solve_compose(cams, views, ccfg)
    raise DisposeInputError(f"unknown solver '{name}'", field="--solver", fix=f"use one of {list(SOLVER_NAMES)}")
