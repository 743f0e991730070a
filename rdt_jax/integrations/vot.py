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
- several objects (VOTS multi-object stacks) get one tracker each, sharing the weights;
  objects a frame message adds (TraX 4) are started on that frame.
- an object that cannot be started (an empty region, a box outside the image, an image that
  cannot be decoded) ends the session with the reason (TraX's quit message), so the toolkit
  records an error instead of a frozen box.
- the toolkit's ``traxpython`` protocol starts ``python -m rdt_jax.integrations.vot`` from
  vot-toolkit 0.9 on (``make vot-test`` pins it); older toolkits import the command instead,
  which starts nothing: there, use ``command = from rdt_jax.integrations import vot; vot.main()``.
- configuration by environment (``env_RDT_MATCHER = ncc`` in ``trackers.ini``):
  ``RDT_MATCHER``, ``RDT_VARIANT`` (default: the best shipped ones), ``RDT_WEIGHTS``;
  ``RDT_TRAX_LOG=1`` logs the protocol to stderr (``RDT_TRAX_LOG=FILE``: to that file),
  never to stdout, which is the TraX channel.
- Ctrl-C: ``rdt: interrupted`` on stderr, exit 130 at once (the client sees the connection end).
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
    """A TraX region (rectangle, polygon or mask) -> ``(x, y, w, h)``; None if empty or of
    another type (libtrax makes a region with NaN values a ``special`` one)."""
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


def _log_target(setting: Optional[str]):
    """``RDT_TRAX_LOG`` -> the ``log`` argument of trax's ``Server``: ``1`` -> stderr (trax's
    own ``log=True`` prints to stdout, into the protocol), a path -> that file, else off."""
    if not setting or setting == "0":
        return False
    return "/dev/stderr" if setting == "1" else os.path.abspath(setting)


def _refusal(region, box) -> str:
    """Why an initial region gives no box to start from (``box`` from ``region_to_box``)."""
    if region.type not in ("rectangle", "polygon", "mask"):
        return (f"a {region.type} region (libtrax's name for a region with NaN values, or of "
                "another type): expected a rectangle, polygon or mask")
    if box is not None and not np.all(np.isfinite(box)):
        return f"a {region.type} region with NaN or infinite values"
    return f"an empty {region.type} region"


class _Refused(Exception):
    """An object that cannot be started; the message says why."""


def _start(frame, region, params, why_no_frame: str = ""):
    """A tracker started on ``region`` in ``frame`` (None: unreadable, ``why_no_frame``
    saying why), or ``_Refused``."""
    from rdt_jax.errors import InputError
    b = region_to_box(region)
    if frame is None:
        raise _Refused(f"the frame that starts an object cannot be read ({why_no_frame})")
    if b is None or not np.all(np.isfinite(b)):
        raise _Refused(_refusal(region, b))
    trk = _make_tracker(params)
    try:
        trk.init(frame, b)
    except InputError as e:
        raise _Refused(str(e)) from None
    return trk, b


def serve(log=False) -> int:
    """Run the TraX loop until the client quits. Returns the process exit code.
    ``log``: trax's ``Server`` argument (True: its stdout, which is the channel; see
    ``_log_target``)."""
    _import_trax()
    from trax import Image, Region, Server, TraxStatus
    from trax.region import Rectangle

    from rdt_jax import datasets

    trackers: List = []
    boxes: List[Box] = []
    conf: List[float] = []
    # the settings (RDT_MATCHER, RDT_VARIANT, RDT_WEIGHTS) are read before the handshake, so
    # a bad one is main's one-line error on stderr (which the toolkit logs) and no session
    # starts; every object starts from these parameters
    first_params = _make_tracker().params
    heard = []          # requests received: none means no client is on stdin/stdout

    def reply(server):
        out = []
        for b, c in zip(boxes, conf):
            out.append((Rectangle.create(*b), {"confidence": f"{c:.4f}"}))
        server.status(out)

    from trax import TraxException
    try:                            # the handshake (hello) is written here
        server = Server([Region.RECTANGLE, Region.POLYGON, Region.MASK], [Image.PATH],
                        tracker_name="rdt", tracker_description="RDT (JAX/Flax)",
                        tracker_family="rdt_jax", multiobject=True, log=log)
    except TraxException as e:
        print(f"rdt: error: the TraX handshake failed: {e}", file=sys.stderr)
        return 2

    def session():
        """The request loop; returns None when the client quits, else the reason to end."""
        params = first_params
        while True:
            req = server.wait()
            heard.append(req.type)
            if req.type in (TraxStatus.QUIT, TraxStatus.ERROR):
                break
            why_no_frame = ""
            try:
                frame = datasets.read_frame(_image_path(req.image))
            except datasets.FrameError as e:
                frame, why_no_frame = None, str(e)
                if req.type != TraxStatus.INITIALIZE and not req.objects:
                    print(f"rdt: warning: {e}; keeping the last boxes", file=sys.stderr)
            if req.type == TraxStatus.INITIALIZE:
                for state in (trackers, boxes, conf):
                    state.clear()
            else:                       # the objects' next frame
                for k, trk in enumerate(trackers):
                    if frame is not None:
                        boxes[k] = trk.update(frame)
                        conf[k] = float(trk.info.peaks[int(trk.info.chosen)])
            try:                        # the objects this message starts (all, or new ones)
                for region, _props in req.objects or []:
                    trk, b = _start(frame, region, params, why_no_frame)
                    params = trk.params
                    trackers.append(trk)
                    boxes.append(b)
                    conf.append(1.0)
            except _Refused as e:
                return f"object {len(trackers) + 1} not started: {e}"
            reply(server)

    reason = None
    try:
        reason = session()
    except TraxException:           # the connection itself: nothing to tell a client
        if not heard:
            print(NO_CLIENT, file=sys.stderr)
            return 2
        # libtrax's text here is of no use (a garbled argument count from a closed pipe)
        print(f"rdt: error: the TraX connection broke after {len(heard)} messages, without the "
              "client's quit (it exited, or closed the pipes)", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        try:
            server.quit(reason="interrupted")
        except Exception:           # noqa: BLE001 - the client may be gone too
            pass
        raise
    except BaseException as e:      # a fault of ours: the toolkit is told why
        server.quit(reason=f"{type(e).__name__}: {e}")
        raise
    server.quit(reason=reason)
    if reason is not None:
        print(f"rdt: error: {reason}", file=sys.stderr)
        return 1
    return 0


def _exit_on_sigint() -> None:
    """Ctrl-C ends the server at once: one line, exit 130. A ``KeyboardInterrupt`` would
    not do: libtrax retries its read of the next message when a signal interrupts it, and
    one raised inside JAX's garbage-collection hook is lost, so the server hung on."""
    import signal

    from rdt_jax import interrupts
    if interrupts.inert():
        return

    def stop(signum, frame):
        os.write(2, b"rdt: interrupted\n")
        os._exit(130)               # no teardown: XLA's threads can crash it
    signal.signal(signal.SIGINT, stop)


def _is_devnull(f) -> bool:
    try:
        return os.path.samefile(f"/proc/self/fd/{f.fileno()}", os.devnull)
    except (OSError, ValueError):
        return False


NO_CLIENT = ("rdt: error: no TraX client on stdin/stdout: this server is started by a TraX "
             "client such as the VOT toolkit (integrations/vot/trackers.ini), not by hand")


def main(argv=None) -> int:
    import warnings
    from rdt_jax.errors import InputError
    try:
        _import_trax()
    except ImportError as e:
        print(f"rdt: error: {e}", file=sys.stderr)
        return 2
    # no client: a terminal (libtrax would wait for one forever) or /dev/null (said at once,
    # before JAX is imported to load the settings)
    by_hand = sys.stdin is None or sys.stdin.isatty() or _is_devnull(sys.stdin)
    if by_hand and not any(os.environ.get(k) for k in ("TRAX_SOCKET", "TRAX_IN", "TRAX_OUT")):
        print(NO_CLIENT, file=sys.stderr)
        return 2
    _exit_on_sigint()
    saved = warnings.formatwarning                  # one line, not <frozen runpy>:88: ...
    warnings.formatwarning = lambda message, *a, **k: f"rdt: warning: {message}\n"
    try:
        return serve(log=_log_target(os.environ.get("RDT_TRAX_LOG")))
    except (ImportError, InputError) as e:     # a bad RDT_MATCHER / RDT_VARIANT / RDT_WEIGHTS
        print(f"rdt: error: {e}", file=sys.stderr)
        return 2
    finally:
        warnings.formatwarning = saved


if __name__ == "__main__":
    sys.exit(main())
