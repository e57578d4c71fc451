"""The benchmarks' real data: Shelf's test frames (BODY25 detections) from the default data root."""
from __future__ import annotations

from dispose.data.frames import Frame


def shelf_test_frames() -> list[Frame] | None:
    """Shelf test frames 300..600 with the real BODY25 detections, or ``None`` when the data is not
    under the data root (``$DISPOSE_DATA``, default ``../shared/data``)."""
    from dispose.data.paths import default_data_root
    shelf = default_data_root() / "shelf"
    if not shelf.is_dir():
        return None
    from dispose.data.shelf import load_shelf_campus
    return load_shelf_campus(shelf, "shelf", split="test")
