"""The matcher interface: what the tracker, the policy and the trainers rely on.

A matcher turns a template crop and a search crop into a confidence map. The tracker
only ever calls the methods below, so a new matcher is one module under
``rdt_jax/matchers`` and one line in the registry (``rdt_jax/matchers/__init__.py``), or,
outside the package, ``matchers.register(name, cls)`` or an ``rdt_jax.matchers`` entry
point (README, "Adding a matcher"). A change to a packaged matcher that moves its boxes
raises its ``api.MATCHER_REVISION``, so cached results are recomputed.

Conventions
-----------
- Frames and crops are float32 RGB in [0, 255], shape ``(H, W, 3)``.
- Boxes are ``(cx, cy, w, h)`` float32 arrays in frame pixels (centre form) inside the
  numerical core; the public API speaks ``(x, y, w, h)`` top-left form.
- Every method works on ONE template / ONE search crop (unbatched); the tracker batches
  with ``jax.vmap``.
"""
from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple, Tuple

import jax
import jax.numpy as jnp
import numpy as np

from rdt_jax import crops

Params = Any
Array = jax.Array


class PoolOut(NamedTuple):
    """What ``Matcher.evaluate_pool`` returns for a pool of N templates (one frame).

    maps: ``(N, 31, 31)`` confidence maps the policy sees (unshifted crop, unit scale).
    boxes: ``(N, 4)`` the box ``(cx, cy, w, h)`` each template would produce (pixels).
    peaks: ``(N,)`` each template's map maximum (the ``ml`` criterion).
    """

    maps: Array
    boxes: Array
    peaks: Array


@dataclasses.dataclass(frozen=True)
class Matcher:
    """Base class; subclasses are frozen dataclasses (hashable, so usable as jit statics).

    Attributes:
      name: registry name (``ncc``, ``ycnn``, ``xcorr``, ``xcorr_nano``, ``nanotrack``).
      template_size: side of the template crop fed to ``embed_template`` (pixels).
      search_size: side of the search crop fed to ``embed_search`` (pixels).
      map_size: side of the confidence map returned by ``head`` (cells); the policy
        network always sees 31×31.
      template_context: the template crop covers the box enlarged by this fraction of its
        size on each axis (0 = exactly the box, as in the paper's Table 1 input).
      search_factor: the search crop covers ``search_factor ×`` the target's (w, h).
      map_span: fraction of the search crop's side the map's cell centres span (1.0: the
        first and last cells sit on the crop's edges; 0.5 for a "valid" correlation of a
        template half the search crop's size).
      learned: whether the matcher has trainable weights.
    """

    name: str = "base"
    template_size: int = 48
    search_size: int = 120
    map_size: int = 31
    template_context: float = 0.0
    search_factor: float = 2.0
    map_span: float = 1.0
    learned: bool = False

    # ----- parameters ---------------------------------------------------------------
    def init_params(self, rng: Array) -> Params:
        """Random (or, for non-learned matchers, empty) parameters."""
        del rng
        return {}

    def export_params(self, params: Params) -> Params:
        """The part of ``params`` a weights file stores (default: all of it)."""
        return params

    # ----- geometry -----------------------------------------------------------------
    def template_window(self, box: Array) -> Array:
        """Crop window ``(cx, cy, w, h)`` of the template for target ``box`` (centre form)."""
        s = 1.0 + self.template_context
        return jnp.stack([box[0], box[1], box[2] * s, box[3] * s])

    def search_window(self, box: Array, scale: Array | float = 1.0) -> Array:
        """Crop window of the search image around ``box``; ``scale`` multiplies its size."""
        f = self.search_factor * scale
        return jnp.stack([box[0], box[1], box[2] * f, box[3] * f])

    def crop_template(self, frame: Array, box: Array, fill: Array) -> Array:
        """``(T, T, 3)`` template crop."""
        return crops.crop(frame, self.template_window(box), self.template_size, fill)

    def crop_search(self, frame: Array, window: Array, fill: Array) -> Array:
        """``(S, S, 3)`` search crop of ``window`` (centre form)."""
        return crops.crop(frame, window, self.search_size, fill)

    # ----- networks -----------------------------------------------------------------
    def embed_template(self, params: Params, template: Array, train: bool = False,
                       rng: Array | None = None) -> Any:
        """Template side, computed once per template: ``(T, T, 3)`` -> pytree."""
        raise NotImplementedError

    def pool_embed(self, params: Params, template: Array, ref: Any = None,
                   train: bool = False, rng: Array | None = None) -> Any:
        """The pool entry of a template: what ``head`` reads for it. ``ref`` is the pool's
        initial entry (None: ``template`` is the initial template). Default:
        ``embed_template``; a matcher that scores a template against the initial one
        (``XCorrNanoMatcher(ref_quality=True)``) overrides it."""
        return self.embed_template(params, template, train=train, rng=rng)

    def embed_search(self, params: Params, search: Array, train: bool = False,
                     rng: Array | None = None) -> Any:
        """Search side, once per search crop: ``(S, S, 3)`` -> pytree."""
        raise NotImplementedError

    def head(self, params: Params, t_emb: Any, s_emb: Any, train: bool = False,
             rng: Array | None = None) -> Array:
        """Confidence map ``(map_size, map_size)`` in [0, 1] for one template/search pair."""
        raise NotImplementedError

    def logits(self, params: Params, t_emb: Any, s_emb: Any, train: bool = False,
               rng: Array | None = None) -> Array:
        """Pre-sigmoid map (used by training losses); default: inverse of ``head``."""
        m = jnp.clip(self.head(params, t_emb, s_emb, train, rng), 1e-6, 1 - 1e-6)
        return jnp.log(m) - jnp.log1p(-m)

    def match(self, params: Params, template: Array, search: Array) -> Array:
        """Unsplit network: ``head(embed_template(t), embed_search(s))``."""
        return self.head(params, self.embed_template(params, template),
                         self.embed_search(params, search))

    # ----- localisation -------------------------------------------------------------
    def policy_map(self, head_out: Array) -> Array:
        """The 31×31 map the policy network sees (identity for 31×31 matchers)."""
        return head_out

    def peak_offset(self, conf: Array, subcell: bool = False) -> Tuple[Array, Array]:
        """Peak of a map as an offset from the search-crop centre.

        Returns ``(offset, peak)``: ``offset`` is ``(dx, dy)`` in units of the search
        crop's side (so -0.5..0.5 spans the crop), ``peak`` the map's maximum. Of cells
        tied at the maximum (within ``TIE``: a flat or saturated map, float round-off)
        the one nearest the centre wins, so a map that says nothing moves nothing (a
        first-index argmax would pick the top-left one and walk the box up and left).
        """
        n = conf.shape[-1]
        flat = conf.reshape(-1)
        top = flat.max()
        idx = jnp.argmin(jnp.where(flat >= top - TIE, _centre_dist2(n), jnp.inf))
        iy, ix = idx // n, idx % n
        pos = jnp.stack([ix, iy]).astype(jnp.float32)
        if subcell:
            pos = pos + _parabolic(conf, iy, ix)
        off = (pos / (n - 1) - 0.5) * self.map_span
        return off, top

    def _search_windows(self, box: Array, cfg: Any) -> Tuple[Array, Array]:
        """``evaluate_pool``'s crop windows around ``box``: one per scale ``(S, 4)``, and
        the shifted ones at every scale ``(S, M, 4)`` (up, down, left, right by
        ``cfg.shift`` of the box, and the centre if ``cfg.shift_include_center``)."""
        scales = jnp.asarray(cfg.scales, jnp.float32)
        windows = jax.vmap(lambda sc: self.search_window(box, sc))(scales)
        offs = [(0.0, -1.0), (0.0, 1.0), (-1.0, 0.0), (1.0, 0.0)]
        if cfg.shift_include_center:
            offs.append((0.0, 0.0))
        offs = jnp.asarray(offs, jnp.float32)                                   # (M, 2)
        centres_m = box[:2][None] + offs * cfg.shift * box[2:][None]            # (M, 2)
        wins = jax.vmap(lambda sc: jax.vmap(
            lambda c: self.search_window(jnp.concatenate([c, box[2:]]), sc))(centres_m))(scales)
        return windows, wins

    def _overrides(self, owner: type, *names: str) -> bool:
        """Whether this object's class replaces any of ``owner``'s methods ``names``."""
        return any(getattr(type(self), n) is not getattr(owner, n) for n in names)

    def template_windows(self, box: Array) -> Array | None:
        """``(1, 4)``: the window ``crop_template`` crops around ``box``; ``None`` (always
        compute the padding colour) for a subclass that overrides ``crop_template``."""
        if self._overrides(Matcher, "crop_template"):
            return None
        return self.template_window(box)[None]

    def crop_windows(self, box: Array, cfg: Any) -> Array | None:
        """``(K, 4)``: every window ``evaluate_pool`` may crop around ``box`` (centre
        form), so that the tracker computes the padding colour only for frames where one
        of them leaves the frame (``crops.padding_colour``). ``None`` (always compute it)
        for a subclass that overrides ``evaluate_pool`` or ``crop_search`` without
        overriding this."""
        if self._overrides(Matcher, "evaluate_pool", "crop_search"):
            return None
        windows, wins = self._search_windows(box, cfg)
        return jnp.concatenate([windows, wins.reshape(-1, 4)], axis=0)

    def evaluate_pool(self, params: Params, frame: Array, box: Array, pool: Any,
                      fill: Array, cfg: Any) -> PoolOut:
        """Run every template of the pool on one frame (Algorithm 1, lines 4-9).

        ``pool`` is the stacked template embeddings (leading axis N). For each template:
        the unit-scale map (the policy's input), the scale pyramid ``cfg.scales`` (the
        scale with the highest peak wins), then ``len(offsets)`` shifted crops at that
        scale whose peak positions are averaged. Templates, scales and shifts are vmapped;
        each search crop is embedded once per frame and shared by the templates: S + M
        embeddings (S scales, M shifts) when every template picks the same scale, at most
        S + S·M (3 + 12 with the paper's numbers).
        """
        scales = jnp.asarray(cfg.scales, jnp.float32)
        n_s = scales.shape[0]

        def search_emb(window):
            return self.embed_search(params, self.crop_search(frame, window, fill))

        windows, wins = self._search_windows(box, cfg)                          # (S, 4), (S, M, 4)
        s_embs = jax.vmap(search_emb)(windows)
        # (N, S, m, m): every template against every scale
        maps = jax.vmap(lambda t: jax.vmap(lambda s: self.head(params, t, s))(s_embs))(pool)
        peaks_s = maps.reshape(maps.shape[0], n_s, -1).max(-1)                 # (N, S)
        unit = jnp.argmin(jnp.abs(scales - 1.0))
        pen = jnp.where(jnp.arange(n_s) == unit, 1.0, cfg.scale_penalty)
        score = peaks_s * pen[None]
        # another scale must beat the unit one by more than TIE: a tie keeps the size
        best = jnp.where(score[:, unit] >= score.max(1) - TIE, unit, jnp.argmax(score, axis=1))
        best_scale = scales[best]

        # Shifted crops around the previous centre, at each template's best scale. A
        # shifted window depends on the scale, not on the template, so each (scale, shift)
        # crop is embedded once and shared by every template whose best scale it is; a
        # scale no template picked is skipped (``lax.cond``: a real branch when tracking,
        # both branches under ``vmap``, as in the batched rollouts).
        embed_all = jax.vmap(search_emb)
        zeros = jax.tree_util.tree_map(lambda a: jnp.zeros(a.shape, a.dtype), jax.eval_shape(embed_all, wins[0]))
        shift_embs = [jax.lax.cond(jnp.any(best == k), embed_all, lambda _: zeros, wins[k])
                      for k in range(n_s)]                                      # static loop over scales
        shift_embs = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *shift_embs)  # (S, M, ...)

        def one_template(t, k):
            def one_shift(w, e):
                off, _ = self.peak_offset(self.head(params, t, e), cfg.subcell)
                return w[:2] + off * w[2:]
            return jax.vmap(one_shift)(wins[k], jax.tree_util.tree_map(lambda a: a[k], shift_embs)).mean(0)

        centres = jax.vmap(one_template)(pool, best)                            # (N, 2)
        new_wh = box[2:][None] * (1.0 + cfg.scale_lr * (best_scale[:, None] - 1.0))
        boxes = jnp.concatenate([centres, new_wh], axis=1)
        unit_maps = maps[:, unit]
        return PoolOut(jax.vmap(self.policy_map)(unit_maps), boxes, peaks_s[:, unit])


# Map values closer than this to the maximum are ties (round-off of a flat map is ~1e-7).
TIE = 1e-6


def _centre_dist2(n: int) -> np.ndarray:
    """``(n*n,)`` squared distance of each cell of an ``n×n`` map from its centre."""
    c = (n - 1) / 2.0
    yy, xx = np.mgrid[0:n, 0:n]
    return ((xx - c) ** 2 + (yy - c) ** 2).reshape(-1).astype(np.float32)


def _parabolic(conf: Array, iy: Array, ix: Array) -> Array:
    """Sub-cell ``(dx, dy)`` from a parabola through the peak and its neighbours."""
    n = conf.shape[-1]

    def fit(a, b, c):
        den = a - 2 * b + c
        return jnp.where(jnp.abs(den) > 1e-9, 0.5 * (a - c) / den, 0.0)

    xm, xp = jnp.clip(ix - 1, 0, n - 1), jnp.clip(ix + 1, 0, n - 1)
    ym, yp = jnp.clip(iy - 1, 0, n - 1), jnp.clip(iy + 1, 0, n - 1)
    dx = fit(conf[iy, xm], conf[iy, ix], conf[iy, xp])
    dy = fit(conf[ym, ix], conf[iy, ix], conf[yp, ix])
    # on the border one neighbour is the peak itself: no fit (it would give a full -/+0.5)
    dx = jnp.where((ix == 0) | (ix == n - 1), 0.0, dx)
    dy = jnp.where((iy == 0) | (iy == n - 1), 0.0, dy)
    return jnp.clip(jnp.stack([dx, dy]), -0.5, 0.5)
