"""Where the real datasets live: ``$DISPOSE_DATA``, else ``../shared/data`` beside the checkout."""
from __future__ import annotations

import os
from pathlib import Path

DATA_ENV_VAR = "DISPOSE_DATA"


def default_data_root() -> Path:
    """The data root: ``$DISPOSE_DATA`` if set, else the first existing ``shared/data`` above the cwd or above
    the source checkout this package runs from (not above an installed package's site-packages, where an
    unrelated ``shared/data`` may lie)."""
    env = os.environ.get(DATA_ENV_VAR)
    if env:
        return Path(env)
    checkout = Path(__file__).resolve().parents[3]  # src/dispose/data/paths.py -> the repository
    starts = [Path.cwd()] + ([checkout] if (checkout / "pyproject.toml").is_file() else [])
    for start in starts:
        for parent in [start, *start.parents]:
            cand = parent.parent / "shared" / "data"
            if cand.is_dir():
                return cand
    return Path("../shared/data")
