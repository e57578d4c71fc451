"""One table cell of a method's score on a dataset, shared by the docs scripts that compare settings.

Shelf: average PCP (standard / release head convention); other datasets: pose mAP, Recall@500, MPJPE.
"""
from dispose.pipeline.run import score_panoptic15, score_pcp


def score_text(dataset: str, frames, preds) -> str:
    """The score of ``preds`` on ``frames`` of ``dataset`` as the docs tables print it."""
    if dataset in ("shelf", "campus"):
        r = score_pcp(frames, preds, dataset)
        return f"PCP {100 * r.voxelpose.average:.2f} / {100 * r.dispose_release.average:.2f} (std / release head)"
    p = score_panoptic15(frames, preds).pose
    return f"mAP {100 * p.map:.2f}, Recall@500 {100 * p.recall500:.2f}, MPJPE {p.mpjpe:.2f} mm"
