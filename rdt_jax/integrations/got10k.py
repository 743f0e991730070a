"""``RDTTracker``: the RDT tracker as a ``got10k.trackers.Tracker`` (GOT-10k toolkit).

    from got10k.experiments import ExperimentOTB
    from rdt_jax.integrations.got10k import RDTTracker

    exp = ExperimentOTB("data/OTB", version=2015)
    exp.run(RDTTracker(matcher="nanotrack"))
    exp.report(["RDT"])

The toolkit hands PIL images (RGB; ``ExperimentVOT`` any mode, or the file's path with
``read_image=False``) to ``init``/``update``; boxes are ``(x, y, w, h)`` numpy arrays. The
step is compiled for a frame size inside ``init`` (``Tracker.warm_up``), so the toolkit's
per-frame times hold tracking only. Every variant is deterministic (``rand`` restarts its
random choices at every ``init``), so repeated runs are skipped. ``got10k`` is optional
(``pip install got10k six``: its datasets import six
without declaring it); importing this module without it raises ``ImportError`` saying how
to install it.
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np

try:
    from got10k.trackers import Tracker as _Got10kTracker
except ImportError as e:  # pragma: no cover - exercised only without got10k
    raise ImportError(
        "rdt_jax.integrations.got10k needs the GOT-10k toolkit: pip install got10k six "
        f"(import failed: {e})") from e

from rdt_jax.api import Tracker
from rdt_jax.errors import InputError

__all__ = ["RDTTracker"]


def _to_array(image) -> np.ndarray:
    """PIL image (any mode), an image file's path or a numpy array -> numpy array for
    ``Tracker``. 16- and 32-bit PIL modes keep their range (``I;16`` and ``I`` as 16-bit,
    ``F`` as float: the API's rule), where ``convert("RGB")`` saturates them."""
    if isinstance(image, np.ndarray):
        return image
    if isinstance(image, (str, Path)):
        from rdt_jax import datasets
        try:
            return datasets.read_frame(image)
        except datasets.FrameError as e:      # a path the caller gave: bad input, one line
            raise InputError(str(e)) from None
    mode = getattr(image, "mode", None)
    if mode is None:            # not a PIL image: None, bytes, a list ...
        raise InputError(f"image must be a PIL image, a numpy array or an image file's path, "
                         f"got {type(image).__name__}")
    if mode.startswith("I;16") or mode in ("I", "F"):
        a = np.asarray(image)
        if mode == "I":         # 16-bit data (PNG, TIFF), whatever one frame's range
            a = np.clip(a, 0, 65535).astype(np.uint16)
        return a
    if mode not in ("RGB", "L"):
        try:
            image = image.convert("RGB")
        except ValueError as e:
            raise InputError(f"cannot convert a PIL image of mode {mode} to RGB ({e})") from None
    return np.asarray(image)


class RDTTracker(_Got10kTracker):
    """RDT in the GOT-10k toolkit's ``Tracker`` interface.

    Args:
      name: the tracker name (result folder) the toolkit records under.
      matcher, variant: as for ``Tracker.from_pretrained`` (None: the best shipped ones), or
        with ``weights`` as for ``Tracker.from_weights`` (None: the file's matcher; ``rdt``
        for a file holding a policy, else ``api.default_variant``'s).
      **kw: passed to ``Tracker`` (``weights``, ``seed``, ``TrackerConfig`` fields).
    """

    def __init__(self, name: str = "RDT", matcher: Optional[str] = None,
                 variant: Optional[str] = None, **kw):
        if kw.get("weights"):
            trk = Tracker.from_weights(kw.pop("weights"), matcher=matcher, variant=variant, **kw)
        else:
            trk = Tracker.from_pretrained(matcher=matcher, variant=variant, **kw)
        super().__init__(name=name, is_deterministic=True)   # rand too: seeded at every init
        self.tracker = trk
        self._warm = set()

    def init(self, image, box):
        img = _to_array(image)
        self.tracker.init(img, box)              # check_box: one InputError for a bad box
        if img.shape not in self._warm:           # compile now, not in a timed update
            self.tracker.warm_up(img)
            self._warm.add(img.shape)

    def update(self, image):
        return np.asarray(self.tracker.update(_to_array(image)), np.float64)
