import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("RDT_SHARED", REPO.parent / "shared"))


def shared_data() -> Path:
    d = Path(os.environ.get("RDT_SHARED_DATA", SHARED / "data"))
    if not (d / "sequences").is_dir():
        pytest.skip(f"real sequences not available ({d}/sequences missing; fresh clones have no ../shared)")
    return d / "sequences"
