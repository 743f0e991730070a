"""Static tracker configuration (hashable, so it can be a ``jax.jit`` static argument)."""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import numbers
from typing import Tuple

from rdt_jax.errors import InputError

VARIANTS = ("rdt", "ml", "rand", "single", "oracle")
SCALE_FROM = ("chosen", "initial", "blend")      # TrackerConfig.scale_from
ADMIT_FROM = ("box", "initial")                 # TrackerConfig.admit_from


MAX_POOL_SIZE = 64           # templates (the paper's pool holds 4)
MAX_INTERVAL = 10_000_000    # frames between template updates


@dataclasses.dataclass(frozen=True)
class TrackerConfig:
    """Every number of the paper's Algorithm 1, plus the options we add (documented).

    Paper values (SPEC.md): pool of 4 templates including the initial one, a template
    added every K = 50 frames, scales {1.05, 1, 1/1.05}, four shifted crops at 20 % of
    the target's w/h, search crop = 2 × the target.
    """

    pool_size: int = 4
    interval: int = 50                      # K, frames between template additions
    scales: Tuple[float, ...] = (1.05, 1.0, 1.0 / 1.05)
    shift: float = 0.2                      # fraction of target w (x shifts) / h (y shifts)
    # The paper's final text averages the four shifted crops; its earlier draft also
    # averaged the unshifted one. We follow the final text (4 crops) by default.
    shift_include_center: bool = False
    keep_initial: bool = True               # the initial template is never discarded
    variant: str = "rdt"                    # rdt | ml | rand | single | oracle
    sample: bool = False                    # rdt: sample a ~ pi (training) instead of argmax
    # Scale rule. The paper: the scale with the highest response wins, size jumps to it.
    # ``scale_penalty`` < 1 multiplies the peak of non-unit scales (SiamFC-style) and
    # ``scale_lr`` < 1 damps the size update; 1.0 / 1.0 is the paper's rule.
    scale_penalty: float = 1.0
    scale_lr: float = 1.0
    subcell: bool = False                   # parabolic sub-cell peak (off in the paper)
    # Where the box's size comes from. "chosen" (the paper): the chosen template's best
    # scale. "initial": the position is the chosen template's, the size the initial
    # template's best scale, so a template cut from a box of the wrong size cannot pass
    # that size on to the box (nor, through it, to the templates cut later). "blend": the
    # position is the chosen template's, the size the geometric mean of the chosen and the
    # initial template's best-scale sizes (a newer template can move the size, but only
    # half as far unless the initial template agrees).
    scale_from: str = "chosen"
    # Where a new template is cut. "box" (the paper): at the frame's tracked box.
    # "initial": at the box the initial template gives in that frame, so a template cut
    # while a newer one steers the box does not inherit that template's offset.
    admit_from: str = "box"
    # Each new template's pool entry, mixed with the initial template's:
    # ``template_mix * initial + (1 - template_mix) * new`` (leaf by leaf). 0.0 (the
    # paper): the new template alone. A mix keeps every template anchored to the target's
    # first appearance while still following its change (a linear template update).
    template_mix: float = 0.0
    min_size: float = 4.0                   # pixels; boxes never shrink below this

    def __post_init__(self):
        self._check_types()
        if self.variant not in VARIANTS:
            raise InputError(f"unknown variant {self.variant!r}; choose from {', '.join(VARIANTS)}")
        if self.scale_from not in SCALE_FROM:
            raise InputError(f"unknown scale_from {self.scale_from!r}; choose from {', '.join(SCALE_FROM)}")
        if self.admit_from not in ADMIT_FROM:
            raise InputError(f"unknown admit_from {self.admit_from!r}; choose from {', '.join(ADMIT_FROM)}")
        if not 0.0 <= self.template_mix <= 1.0:
            raise InputError(f"template_mix must be in [0, 1], not {self.template_mix}")
        anchored = [f"{k}={v!r}" for k, v, paper in (("scale_from", self.scale_from, "chosen"),
                    ("admit_from", self.admit_from, "box"), ("template_mix", self.template_mix, 0.0))
                    if v != paper]
        if not self.keep_initial and anchored:   # slot 0 is the initial template only if kept
            raise InputError(f"{', '.join(anchored)} uses the initial template, which "
                             "keep_initial=False lets the pool discard")
        if not 1 <= self.pool_size <= MAX_POOL_SIZE:     # every template is searched each frame
            raise InputError(f"pool_size must be in [1, {MAX_POOL_SIZE}], not {self.pool_size}")
        if not 1 <= self.interval <= MAX_INTERVAL:       # ages are int32 on the device
            raise InputError(f"interval must be in [1, {MAX_INTERVAL:,}] frames, not {self.interval}")
        if not self.scales:
            raise InputError("scales must not be empty")
        if not all(math.isfinite(float(s)) and float(s) > 0 for s in self.scales):
            raise InputError(f"scales must be positive numbers, not {self.scales}")
        if not 0.0 <= self.scale_lr <= 1.0:      # also rejects NaN
            raise InputError(f"scale_lr must be in [0, 1], not {self.scale_lr}")
        if not 0.0 < self.scale_penalty <= 1.0:
            raise InputError(f"scale_penalty must be in (0, 1], not {self.scale_penalty}")
        if not 0.0 <= self.shift < 1.0:
            raise InputError(f"shift must be in [0, 1), not {self.shift}")
        if not 0.0 < self.min_size < math.inf:
            raise InputError(f"min_size must be a positive number, not {self.min_size}")
        object.__setattr__(self, "scales", tuple(float(s) for s in self.scales))

    def _check_types(self) -> None:
        """Each field of its declared kind (numpy scalars taken as Python ones), so that
        ``interval="20"`` or ``interval=2.5`` is one line naming the field."""
        for f in dataclasses.fields(self):
            v, kind = getattr(self, f.name), f.type
            is_bool = type(v).__name__ in ("bool", "bool_")     # Python's or numpy's
            if kind == "int":
                ok, want, cast = isinstance(v, numbers.Integral) and not is_bool, "an integer", int
            elif kind == "float":
                ok, want, cast = isinstance(v, numbers.Real) and not is_bool, "a number", float
            elif kind == "bool":
                ok, want, cast = is_bool, "True or False", bool
            elif kind == "str":
                ok, want, cast = isinstance(v, str), "a string", str
            else:
                continue
            if not ok:
                raise InputError(f"{f.name} must be {want}, not {v!r}")
            object.__setattr__(self, f.name, cast(v))

    def replace(self, **kw) -> "TrackerConfig":
        return dataclasses.replace(self, **kw)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def digest(self) -> str:
        """Short stable hash (for result caches)."""
        blob = json.dumps(self.to_dict(), sort_keys=True).encode()
        return hashlib.sha1(blob).hexdigest()[:12]
