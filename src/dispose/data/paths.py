"""Where the real datasets live: ``$DISPOSE_DATA``, else ``../shared/data`` beside the checkout."""
from __future__ import annotations

import os
from pathlib import Path

DATA_ENV_VAR = "DISPOSE_DATA"


def default_data_root() -> Path:
    """The data root: ``$DISPOSE_DATA`` if set, else the first existing ``shared/data`` above the cwd/package."""
    env = os.environ.get(DATA_ENV_VAR)
    if env:
        return Path(env)
    for start in (Path.cwd(), Path(__file__).resolve()):
        for parent in [start, *start.parents]:
            cand = parent.parent / "shared" / "data"
            if cand.is_dir():
                return cand
    return Path("../shared/data")
