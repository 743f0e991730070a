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


def synthetic_sequences(root: Path, seeds=(1, 2), n_frames: int = 30) -> Path:
    """Small synthetic sequences ``syn<seed>`` written under ``root`` (the policy smoke
    config's training sequences); returns ``root``."""
    from rdt_jax import synthetic
    for s in seeds:
        synthetic.write_sequence(synthetic.make_sequence(s, n_frames=n_frames, size=(128, 96),
                                                         target_size=(24, 24), name=f"syn{s}"),
                                 root / f"syn{s}")
    return root
