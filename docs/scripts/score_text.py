"""One table cell of a method's score on a dataset, shared by the docs scripts that compare settings.

Shelf: average PCP (standard / release head convention); other datasets: pose mAP, Recall@500, MPJPE.
For synthetic frames also the people counts (predicted, ghosts, missed).
"""
import numpy as np

from dispose.pipeline.run import score_panoptic15, score_pcp

GHOST_MM = 500.0  # the Recall@500 radius


def score_text(dataset: str, frames, preds) -> str:
    """The score of ``preds`` on ``frames`` of ``dataset`` as the docs tables print it."""
    if dataset in ("shelf", "campus"):
        r = score_pcp(frames, preds, dataset)
        return f"PCP {100 * r.voxelpose.average:.2f} / {100 * r.dispose_release.average:.2f} (std / release head)"
    p = score_panoptic15(frames, preds).pose
    return f"mAP {100 * p.map:.2f}, Recall@500 {100 * p.recall500:.2f}, MPJPE {p.mpjpe:.2f} mm"


def counts_text(frames, preds) -> str:
    """Predicted / true people, ghosts and misses (root distances against the simulator's people)."""
    predicted = ghosts = missed = 0
    for f, p in zip(frames, preds):
        predicted += p.poses.shape[0]
        if not p.poses.shape[0]:
            missed += f.gt.num_people
            continue
        d = np.linalg.norm(p.poses[:, None, 2] - f.gt.poses[None, :, 2], axis=-1)  # (P, G) mm
        ghosts += int((d.min(1) > GHOST_MM).sum())
        missed += int((d.min(0) > GHOST_MM).sum())
    true = sum(f.gt.num_people for f in frames)
    return f"{predicted} for {true} true, {ghosts} ghosts, {missed} missed"
