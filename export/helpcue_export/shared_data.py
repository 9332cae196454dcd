"""Where the shared development data lives: the corpora and media the project may train
and measure on but does not vendor (licences, size).

``$HELPCUE_SHARED_DIR`` names the folder that holds ``data/``; without it, ``../shared``
beside the repository, as CI lays it out. Code that needs a file from there says so
and skips (tests) or leaves it out (evaluation) with the reason when it is absent.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["REPO", "shared_data_dir"]

REPO = Path(__file__).resolve().parents[2]


def shared_data_dir() -> Path:
    """``$HELPCUE_SHARED_DIR/data``, else ``../shared/data`` beside the repository."""
    return Path(os.environ.get("HELPCUE_SHARED_DIR", REPO.parent / "shared")) / "data"
