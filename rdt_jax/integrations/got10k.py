"""``RDTTracker``: the RDT tracker as a ``got10k.trackers.Tracker`` (GOT-10k toolkit).

    from got10k.experiments import ExperimentOTB
    from rdt_jax.integrations.got10k import RDTTracker

    exp = ExperimentOTB("data/OTB", version=2015)
    exp.run(RDTTracker(matcher="nanotrack"))
    exp.report(["RDT"])

The toolkit hands PIL images (RGB) to ``init``/``update``; boxes are ``(x, y, w, h)``
numpy arrays. ``got10k`` is optional (``pip install got10k six``: its datasets import six
without declaring it); importing this module without it raises ``ImportError`` saying how
to install it.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

try:
    from got10k.trackers import Tracker as _Got10kTracker
except ImportError as e:  # pragma: no cover - exercised only without got10k
    raise ImportError(
        "rdt_jax.integrations.got10k needs the GOT-10k toolkit: pip install got10k six "
        f"(import failed: {e})") from e

from rdt_jax.api import Tracker

__all__ = ["RDTTracker"]


def _to_array(image) -> np.ndarray:
    """PIL image (any mode) or numpy array -> numpy array for ``Tracker``."""
    if isinstance(image, np.ndarray):
        return image
    mode = getattr(image, "mode", None)
    if mode is not None and mode not in ("RGB", "L"):
        image = image.convert("RGB")
    return np.asarray(image)


class RDTTracker(_Got10kTracker):
    """RDT in the GOT-10k toolkit's ``Tracker`` interface.

    Args:
      name: the tracker name (result folder) the toolkit records under.
      matcher, variant: as for ``Tracker.from_pretrained`` (None: the best shipped ones), or
        with ``weights`` as for ``Tracker.from_weights`` (None: the file's matcher; ``rdt``
        for a file holding a policy, else ``ml``).
      **kw: passed to ``Tracker`` (``weights``, ``seed``, ``TrackerConfig`` fields).
    """

    def __init__(self, name: str = "RDT", matcher: Optional[str] = None,
                 variant: Optional[str] = None, **kw):
        if kw.get("weights"):
            trk = Tracker.from_weights(kw.pop("weights"), matcher=matcher, variant=variant, **kw)
        else:
            trk = Tracker.from_pretrained(matcher=matcher, variant=variant, **kw)
        super().__init__(name=name, is_deterministic=trk.config.variant != "rand")
        self.tracker = trk

    def init(self, image, box):
        self.tracker.init(_to_array(image), np.asarray(box, np.float64))

    def update(self, image):
        return np.asarray(self.tracker.update(_to_array(image)), np.float64)
