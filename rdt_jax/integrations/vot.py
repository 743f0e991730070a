"""TraX server for the VOT toolkit: ``python -m rdt_jax.integrations.vot``.

The VOT toolkit (``pip install vot-toolkit``) starts this module as a tracker process and
talks TraX to it (``pip install vot-trax``, imported as ``trax``). The registry entry is
``integrations/vot/trackers.ini`` (tracker ``rdt``); check it with::

    vot --registry integrations/vot/trackers.ini test rdt     # or: make vot-test

Protocol details:
- images arrive as file paths (``Image.PATH``, channel ``color``) and are decoded with
  ``rdt_jax.datasets.read_frame``; a frame that cannot be decoded keeps the last boxes.
- the initial regions may be rectangles, polygons or masks: each becomes its axis-aligned
  bounding box; replies are rectangles with a ``confidence`` property (the chosen
  template's map peak).
- several objects (VOTS multi-object stacks) get one tracker each, sharing the weights.
- configuration by environment (``env_RDT_MATCHER = ncc`` in ``trackers.ini``):
  ``RDT_MATCHER``, ``RDT_VARIANT`` (default: the best shipped ones), ``RDT_WEIGHTS``.
"""
from __future__ import annotations

import os
import sys
from typing import List, Optional, Tuple

import numpy as np

Box = Tuple[float, float, float, float]


def _import_trax():
    try:
        import trax  # the vot-trax package
    except ImportError as e:
        raise ImportError("rdt_jax.integrations.vot needs the TraX bindings: pip install vot-trax "
                          f"(import failed: {e})") from e
    return trax


def region_to_box(region) -> Optional[Box]:
    """A TraX region (rectangle, polygon or mask) -> ``(x, y, w, h)``; None if empty."""
    kind = region.type
    if kind == "rectangle":
        x, y, w, h = region.bounds()
        return (float(x), float(y), float(w), float(h))
    if kind == "polygon":
        pts = np.asarray([region.get(i) for i in range(region.size())], np.float64)
        if pts.size == 0:
            return None
        x0, y0 = pts.min(0)
        x1, y1 = pts.max(0)
        return (float(x0), float(y0), float(x1 - x0), float(y1 - y0))
    if kind == "mask":
        m = region.array(normalize=False)
        ox, oy = region.offset()
        ys, xs = np.nonzero(m)
        if xs.size == 0:
            return None
        return (float(ox + xs.min()), float(oy + ys.min()),
                float(xs.max() - xs.min() + 1), float(ys.max() - ys.min() + 1))
    return None


def _make_tracker(params=None):
    from rdt_jax.api import Tracker
    matcher = os.environ.get("RDT_MATCHER") or None
    variant = os.environ.get("RDT_VARIANT") or None
    weights = os.environ.get("RDT_WEIGHTS") or None
    if weights:
        return Tracker.from_weights(weights, matcher=matcher, variant=variant, params=params)
    return Tracker.from_pretrained(matcher=matcher, variant=variant, params=params)


def _image_path(image_dict) -> str:
    img = image_dict.get("color") or next(iter(image_dict.values()))
    return img.path()


def serve(log: bool = False) -> int:
    """Run the TraX loop until the client quits. Returns the process exit code."""
    _import_trax()
    from trax import Image, Region, Server, TraxStatus
    from trax.region import Rectangle

    from rdt_jax import datasets
    from rdt_jax.errors import InputError

    trackers: List = []
    alive: List[bool] = []
    boxes: List[Box] = []
    conf: List[float] = []

    def reply(server):
        out = []
        for b, c in zip(boxes, conf):
            out.append((Rectangle.create(*b), {"confidence": f"{c:.4f}"}))
        server.status(out)

    with Server([Region.RECTANGLE, Region.POLYGON, Region.MASK], [Image.PATH],
                tracker_name="rdt", tracker_description="RDT (JAX/Flax)",
                tracker_family="rdt_jax", multiobject=True, log=log) as server:
        params = None
        while True:
            req = server.wait()
            if req.type in (TraxStatus.QUIT, TraxStatus.ERROR):
                break
            try:
                frame = datasets.read_frame(_image_path(req.image))
            except datasets.FrameError as e:
                print(f"rdt: warning: {e}; keeping the last boxes", file=sys.stderr)
                frame = None
            if req.type == TraxStatus.INITIALIZE:
                trackers, alive, boxes, conf = [], [], [], []
                for region, _props in req.objects:
                    trk = _make_tracker(params)
                    params = trk.params
                    b = region_to_box(region)
                    ok = frame is not None and b is not None
                    if ok:
                        try:
                            trk.init(frame, b)
                        except InputError as e:
                            print(f"rdt: warning: object not tracked: {e}", file=sys.stderr)
                            ok = False
                    trackers.append(trk)
                    alive.append(ok)
                    boxes.append(b if b is not None else (0.0, 0.0, 0.0, 0.0))
                    conf.append(1.0 if ok else 0.0)
            elif frame is not None:
                for k, trk in enumerate(trackers):
                    if not alive[k]:
                        continue
                    boxes[k] = trk.update(frame)
                    a = int(trk.info.chosen)
                    conf[k] = float(trk.info.peaks[a])
            reply(server)
    return 0


def main(argv=None) -> int:
    from rdt_jax.errors import InputError
    try:
        return serve(log=os.environ.get("RDT_TRAX_LOG") == "1")
    except (ImportError, InputError) as e:     # no trax; a bad RDT_MATCHER / RDT_WEIGHTS
        print(f"rdt: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
