"""solvers layer."""
from dispose.solvers.compose import ComposeConfig, ComposeResult, compose_frame, solve_compose

__all__ = ["ComposeConfig", "ComposeResult", "compose_frame", "solve_compose"]
