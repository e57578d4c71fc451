"""MvPose-style cross-view association: epipolar affinity + low-rank multi-way matching.

A training-free Stage I solver after Dong et al. (CVPR'19, TPAMI'21), geometry only
(the re-ID appearance affinity is an optional hook). Legend: V views, N_v detections in
view v, N = sum_v N_v detections stacked view by view, J = 15 Panoptic joints.

1. **Geometric affinity** (:func:`geometric_affinity`): for detections a (view i) and b
   (view j) the symmetric epipolar distance ``D_ab = 1/2 [mean_k d(x_b^k, F_ij x_a^k) +
   mean_k d(x_a^k, F_ji x_b^k)]`` in px, on *undistorted* pixels, with ``F`` re-derived
   from K, R, t (:func:`fundamental_matrices`). Joints: every joint whose score exceeds
   ``epipolar_joint_threshold`` in both detections; the default 0 uses every present joint
   unweighted, as MvPose (which averages all 17 COCO joints). Pairs sharing no joint get
   affinity 0. Same-view entries are ``intra_view_distance_px``, the diagonal 0; if the
   matrix' std is below ``min_std_px`` the diagonal becomes the mean; then
   ``A = sigmoid(-slope * (D - mean) / std)`` with the matrix' global mean and std
   (``affinity_normalisation="zscore"``, MvPose). Global z-scoring is *relative*: with a
   single person every true match sits at or above the mean (e.g. 2 views: z = +1, A ~ 0.007),
   or, after the std < 5 px rule, the z-scores are noise, so lone people are found only by
   chance. ``"fixed"`` maps ``sigmoid(-slope * (D - fixed_center_px) /
   fixed_scale_px)`` instead and works for any number of people. (The pipeline repairs the
   default's lone-person output: views it leaves out are attached, and the two clusters it can
   split a person into are merged, ``PoseTriangulationConfig.merge_split_mm``.)
2. **Fusion** with an optional appearance affinity (N, N) in [0, 1]: geometric mean,
   NaN -> 0 (MvPose's default "geometry mean" metric).
3. **Matching** (:func:`match_svt`): ADMM on ``min <alpha - W, X> + lambda ||X||_*`` over
   symmetric X with unit diagonal, zero same-view blocks, ``0 <= X <= 1`` and optionally
   doubly sub-stochastic blocks (MatchALS / matchSVT). X + Y/mu is symmetric, so the
   singular value thresholding uses an eigendecomposition (``|eig|`` are the singular
   values). Cost O(iters * N^3).
4. **Decoding** (:func:`decode_clusters`): pairs with ``X > binarize_threshold`` are
   merged by union-find, strongest pair first, refusing a merge that would put two
   detections of one view into one person. Without such conflicts the result equals the
   connected components of the binarised graph (a proper closure, unlike MvPose's
   released routine, see the reference notes); with a conflict, the detection with the
   stronger link to the rest of the cluster keeps its place and the other one starts or
   joins another cluster. Clusters with fewer than ``min_cluster_views`` views are dropped.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import torch

from dispose.checks import check_choice
from dispose.data.frames import ViewDetections
from dispose.data.skeletons import PANOPTIC15
from dispose.errors import DisposeInputError
from dispose.geometry import Cameras
from dispose.assignment.types import Association

AppearanceFn = Callable[[Sequence[ViewDetections]], np.ndarray]
_EPS = 1e-12


@dataclass(frozen=True)
class MvPoseConfig:
    """Parameters of :func:`solve_mvpose` (defaults: mvpose ``model_config`` / matchSVT)."""

    alpha: float = 0.5  # mvpose model_config (matchSVT default 0.1): affinity threshold / sparsity
    lambda_rank: float = 50.0  # mvpose / matchSVT: nuclear-norm weight
    mu0: float = 64.0  # matchSVT: initial ADMM penalty
    tol: float = 5e-4  # matchSVT: primal and dual residual tolerance
    max_iters: int = 500  # matchSVT
    dual_stochastic: bool = False  # mvpose dual_stochastic_SVT=False (matchSVT default True)
    dual_stochastic_inner_iters: int = 10  # matchSVT: alternating projections per X-step
    mu_factor: float = 2.0  # matchSVT: mu *= 2 or mu /= 2 ...
    mu_residual_ratio: float = 10.0  # matchSVT: ... when one residual exceeds 10x the other
    binarize_threshold: float = 0.5  # mvpose: X > 0.5 is a match
    min_cluster_views: int = 2  # mvpose: keep clusters with >= 2 members
    intra_view_distance_px: float = 25.0  # mvpose: distance between two detections of one view
    logistic_slope: float = 5.0  # mvpose: A = sigmoid(-5 z)
    min_std_px: float = 5.0  # mvpose: std < 5 -> diagonal reset to the mean
    epipolar_joint_threshold: float = 0.0  # ours: 0 = all present joints (mvpose: all joints)
    affinity_normalisation: str = "zscore"  # mvpose "zscore"; "fixed" = fixed centre/scale below
    fixed_center_px: float = 25.0  # ours, "fixed" mode: distance mapped to affinity 0.5
    fixed_scale_px: float = 25.0  # ours, "fixed" mode: distance scale of the logistic


AFFINITY_NORMALISATIONS = ("zscore", "fixed")


@dataclass(frozen=True)
class SVTResult:
    """Output of :func:`match_svt`.

    Attributes:
        X: (N, N) relaxed symmetric matching matrix in [0, 1].
        primal: per-iteration primal residuals ``||X - Q||_F / N``.
        dual: per-iteration dual residuals ``mu ||X - X_prev||_F / N``.
        iterations: iterations run.
        converged: True when both residuals fell below ``tol``.
    """

    X: np.ndarray
    primal: tuple[float, ...]
    dual: tuple[float, ...]
    iterations: int
    converged: bool


# --------------------------------------------------------------------------- affinity
def fundamental_matrices(cams: Cameras) -> np.ndarray:
    """(V, V, 3, 3) ``F[i, j]`` with ``x_j^T F[i, j] x_i = 0`` for undistorted pixels (zero on i == j)."""
    K = cams.K.detach().cpu().double().numpy()
    R = cams.R.detach().cpu().double().numpy()
    t = cams.t.detach().cpu().double().numpy()
    K_inv = np.linalg.inv(K)
    R_ij = np.einsum("jab,icb->ijac", R, R)  # R_j R_i^T, (V, V, 3, 3)
    t_ij = t[None, :, :] - np.einsum("ijab,ib->ija", R_ij, t)  # t_j - R_ij t_i
    tx = np.zeros(t_ij.shape + (3,))
    tx[..., 0, 1], tx[..., 0, 2], tx[..., 1, 2] = -t_ij[..., 2], t_ij[..., 1], -t_ij[..., 0]
    tx = tx - np.swapaxes(tx, -1, -2)
    E = tx @ R_ij
    F = np.einsum("jba,ijbc,icd->ijad", K_inv, E, K_inv)  # K_j^-T E K_i^-1
    V = K.shape[0]
    F[np.arange(V), np.arange(V)] = 0.0
    return F


def _stack_detections(cams: Cameras, views: Sequence[ViewDetections]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Undistorted pixels (N, J, 2), scores (N, J), view of each detection (N,)."""
    counts = [v.num_detections for v in views]
    N, n_max = sum(counts), max(counts)
    J = views[0].poses.shape[1] if N else PANOPTIC15.num_joints
    pad = np.zeros((len(views), n_max, J, 3))
    for v, det in enumerate(views):
        pad[v, : counts[v]] = det.poses
    uv = cams.undistort_pixels(torch.as_tensor(pad[..., :2], dtype=cams.dtype)).cpu().numpy()
    keep = np.concatenate([np.arange(n_max) < c for c in counts]) if N else np.zeros(0, bool)
    view_of = np.repeat(np.arange(len(views)), counts)
    return uv.reshape(-1, J, 2)[keep], pad[..., 2].reshape(-1, J)[keep], view_of


def epipolar_distances(F: np.ndarray, uv: np.ndarray, score: np.ndarray, view_of: np.ndarray,
                       joint_threshold: float) -> np.ndarray:
    """(N, N) symmetric epipolar distance in px, NaN where two detections share no joint.

    Args:
        F: (V, V, 3, 3) from :func:`fundamental_matrices`.
        uv: (N, J, 2) undistorted pixels; score: (N, J); view_of: (N,) view of each detection.
        joint_threshold: a joint counts when its score exceeds this in both detections.
    """
    x = np.concatenate([uv, np.ones_like(uv[..., :1])], axis=-1)  # (N, J, 3)
    F_ab = F[view_of[:, None], view_of[None, :]]  # (N, N, 3, 3): maps a's points to lines in b
    lines = np.einsum("abij,akj->abki", F_ab, x)  # (N, N, J, 3)
    norm = np.linalg.norm(lines[..., :2], axis=-1)
    d_ab = np.abs(np.einsum("abki,bki->abk", lines, x)) / np.maximum(norm, _EPS)  # dist of x_b to l(x_a)
    ok = (score[:, None, :] > joint_threshold) & (score[None, :, :] > joint_threshold)
    count = ok.sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_ab = np.where(ok, d_ab, 0.0).sum(-1) / count
    return np.where(count > 0, 0.5 * (mean_ab + mean_ab.T), np.nan)


def geometric_affinity(cams: Cameras, views: Sequence[ViewDetections], cfg: MvPoseConfig) -> np.ndarray:
    """(N, N) MvPose geometric affinity in [0, 1] (see the module docstring), NaN-free."""
    uv, score, view_of = _stack_detections(cams, views)
    D = epipolar_distances(fundamental_matrices(cams), uv, score, view_of, cfg.epipolar_joint_threshold)
    same = view_of[:, None] == view_of[None, :]
    D[same] = cfg.intra_view_distance_px
    np.fill_diagonal(D, 0.0)
    if cfg.affinity_normalisation == "fixed":
        z = (D - cfg.fixed_center_px) / cfg.fixed_scale_px
    else:
        finite = np.isfinite(D)
        if D[finite].std() < cfg.min_std_px:
            np.fill_diagonal(D, D[finite].mean())
        mean, std = D[finite].mean(), D[finite].std()
        z = (D - mean) / max(std, _EPS)
    A = 1.0 / (1.0 + np.exp(np.clip(cfg.logistic_slope * z, -700, 700)))
    return np.nan_to_num(A, nan=0.0)


def fuse_affinities(geometric: np.ndarray, appearance: np.ndarray | None) -> np.ndarray:
    """Geometric mean of two (N, N) affinities (MvPose "geometry mean"), NaN -> 0."""
    if appearance is None:
        return geometric
    with np.errstate(invalid="ignore"):
        return np.nan_to_num(np.sqrt(geometric * appearance), nan=0.0)


# --------------------------------------------------------------------------- matching
def project_capped_simplex(M: np.ndarray) -> np.ndarray:
    """Project each row (last axis) of ``M`` (..., C) onto ``{x >= 0, sum(x) <= 1}`` (sort-based)."""
    shape = M.shape
    M = M.reshape(-1, shape[-1])
    x = np.maximum(M, 0.0)
    over = x.sum(-1) > 1.0
    if over.any():
        v = M[over]
        u = -np.sort(-v, axis=-1)
        css = np.cumsum(u, axis=-1) - 1.0
        k = np.arange(1, v.shape[-1] + 1)
        rho = ((u - css / k) > 0).sum(-1)  # >= 1 since the sum exceeds 1
        theta = css[np.arange(v.shape[0]), rho - 1] / rho
        x[over] = np.maximum(v - theta[:, None], 0.0)
    return x.reshape(shape)


def _project_blocks_substochastic(B: np.ndarray, iters: int) -> np.ndarray:
    """Dykstra's alternating projection of blocks (..., n, m) onto row and column sums <= 1, entries >= 0."""
    X, p, q = B.copy(), np.zeros_like(B), np.zeros_like(B)
    for _ in range(iters):
        Yr = project_capped_simplex(X + p)
        p = X + p - Yr
        X = np.swapaxes(project_capped_simplex(np.swapaxes(Yr + q, -1, -2)), -1, -2)
        q = Yr + q - X
    return X


def _project_constraints(X: np.ndarray, bounds: np.ndarray, cfg: MvPoseConfig) -> np.ndarray:
    """Same-view blocks 0, diagonal 1, clip to [0, 1], optional sub-stochastic blocks, symmetrise."""
    V = len(bounds) - 1
    for v in range(V):
        X[bounds[v]:bounds[v + 1], bounds[v]:bounds[v + 1]] = 0.0
    np.fill_diagonal(X, 1.0)
    X = np.clip(X, 0.0, 1.0)
    if cfg.dual_stochastic:
        # all blocks at once, zero-padded to (V, V, n_max, n_max): zero padding stays zero under
        # the projections and does not change any row or column sum
        counts = np.diff(bounds)
        n_max = int(counts.max())
        row = np.concatenate([np.arange(c) for c in counts])
        view = np.repeat(np.arange(V), counts)
        blocks = np.zeros((V, V, n_max, n_max))
        blocks[view[:, None], view[None, :], row[:, None], row[None, :]] = X
        iu, ju = np.triu_indices(V, k=1)
        upper = _project_blocks_substochastic(blocks[iu, ju], cfg.dual_stochastic_inner_iters)
        blocks[iu, ju] = upper
        blocks[ju, iu] = np.swapaxes(upper, -1, -2)
        off = view[:, None] != view[None, :]
        X = np.where(off, blocks[view[:, None], view[None, :], row[:, None], row[None, :]], X)
    return 0.5 * (X + X.T)


def match_svt(W: np.ndarray, counts: Sequence[int], cfg: MvPoseConfig = MvPoseConfig()) -> SVTResult:
    """Low-rank cycle-consistent multi-way matching by ADMM (MatchALS-style SVT).

    Args:
        W: (N, N) affinity in [0, 1], detections stacked view by view.
        counts: V detection counts N_v (sum N).
        cfg: ADMM parameters.
    """
    N = W.shape[0]
    bounds = np.concatenate([[0], np.cumsum(counts)]).astype(int)
    W = 0.5 * (W + W.T)
    np.fill_diagonal(W, 0.0)
    W_cost = cfg.alpha - W
    X, Y, mu = W.copy(), np.zeros_like(W), cfg.mu0
    primal, dual, converged, it = [], [], False, 0
    for it in range(1, cfg.max_iters + 1):
        X_prev = X
        evals, evecs = np.linalg.eigh(X + Y / mu)
        shrunk = np.sign(evals) * np.maximum(np.abs(evals) - cfg.lambda_rank / mu, 0.0)
        Q = (evecs * shrunk) @ evecs.T
        X = _project_constraints(Q - (W_cost + Y) / mu, bounds, cfg)
        Y = Y + mu * (X - Q)
        p_res = float(np.linalg.norm(X - Q) / N)
        d_res = float(mu * np.linalg.norm(X - X_prev) / N)
        primal.append(p_res)
        dual.append(d_res)
        if p_res < cfg.tol and d_res < cfg.tol:
            converged = True
            break
        if p_res > cfg.mu_residual_ratio * d_res:
            mu *= cfg.mu_factor
        elif d_res > cfg.mu_residual_ratio * p_res:
            mu /= cfg.mu_factor
    return SVTResult(X=X, primal=tuple(primal), dual=tuple(dual), iterations=it, converged=converged)


# --------------------------------------------------------------------------- decoding
def decode_clusters(X: np.ndarray, W: np.ndarray, view_of: np.ndarray, cfg: MvPoseConfig) -> list[list[int]]:
    """Clusters (lists of global detection ids, at most one per view) from the relaxed ``X``.

    Pairs with ``X > binarize_threshold`` (and from different views) are merged by union-find,
    strongest first (by X, ties by the affinity W); a merge that would put two detections of one
    view together is refused. Clusters spanning fewer than ``min_cluster_views`` views are dropped.
    """
    N = X.shape[0]
    a, b = np.nonzero(np.triu(X > cfg.binarize_threshold, k=1) & (view_of[:, None] != view_of[None, :]))
    order = np.lexsort((-W[a, b], -X[a, b]))
    parent = np.arange(N)
    views_of_root = [{int(view_of[i])} for i in range(N)]

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return int(i)

    for e in order:
        ra, rb = find(int(a[e])), find(int(b[e]))
        if ra == rb or views_of_root[ra] & views_of_root[rb]:
            continue
        parent[rb] = ra
        views_of_root[ra] |= views_of_root[rb]
    clusters: dict[int, list[int]] = {}
    for i in range(N):
        clusters.setdefault(find(i), []).append(i)
    return [c for c in clusters.values() if len(c) >= cfg.min_cluster_views]


# --------------------------------------------------------------------------- solver
def _check_views(cams: Cameras, views: Sequence[ViewDetections]) -> None:
    if len(views) != cams.num_views:
        raise DisposeInputError(f"{len(views)} views of detections for {cams.num_views} cameras", field="views",
                                fix="pass one ViewDetections per camera (ViewDetections.empty() for none)")
    for v, det in enumerate(views):
        if det.poses.ndim != 3 or det.poses.shape[2] != 3 or det.poses.shape[1] != views[0].poses.shape[1]:
            raise DisposeInputError(f"view {v} poses have shape {det.poses.shape}", field="poses",
                                    fix="pass (N, 15, 3) Panoptic-15 detections (x_px, y_px, score) per view")


def solve_mvpose(cams: Cameras, views: Sequence[ViewDetections], cfg: MvPoseConfig = MvPoseConfig(),
                 appearance: AppearanceFn | None = None) -> Association:
    """Associate the detections of V views into people, MvPose-style.

    Args:
        cams: V cameras (distortion is removed before epipolar distances).
        views: V :class:`ViewDetections` with (N_v, J, 3) poses in px + score.
        cfg: parameters.
        appearance: optional callable ``views -> (N, N)`` appearance affinity in [0, 1], detections
            stacked view by view; fused with the geometric affinity by geometric mean.

    Returns:
        :class:`Association` with ``method="mvpose"``; ``scores`` = mean fused affinity over the
        person's detection pairs; people sorted by descending score.
    """
    check_choice(cfg.affinity_normalisation, AFFINITY_NORMALISATIONS, "affinity_normalisation")
    _check_views(cams, views)
    V = cams.num_views
    counts = [det.num_detections for det in views]
    if sum(c > 0 for c in counts) < cfg.min_cluster_views:
        return Association.empty(V, "mvpose")
    W = geometric_affinity(cams, views, cfg)
    if appearance is not None:
        A_app = np.asarray(appearance(views), dtype=np.float64)
        if A_app.shape != W.shape:
            raise DisposeInputError(f"appearance affinity has shape {A_app.shape}, expected {W.shape}",
                                    field="appearance", fix="return an (N, N) matrix, detections stacked by view")
        W = fuse_affinities(W, A_app)
    svt = match_svt(W, counts, cfg)
    view_of = np.repeat(np.arange(V), counts)
    offsets = np.concatenate([[0], np.cumsum(counts)[:-1]])
    clusters = decode_clusters(svt.X, W, view_of, cfg)
    edges = torch.full((len(clusters), V), -1, dtype=torch.long)
    scores = torch.zeros(len(clusters), dtype=torch.float64)
    for p, members in enumerate(clusters):
        m = np.asarray(members)
        edges[p, torch.as_tensor(view_of[m])] = torch.as_tensor(m - offsets[view_of[m]])
        pair = W[np.ix_(m, m)]
        scores[p] = float(pair[~np.eye(len(m), dtype=bool)].mean())
    order = torch.argsort(-scores, stable=True)
    return Association(edges=edges[order], scores=scores[order], method="mvpose")
