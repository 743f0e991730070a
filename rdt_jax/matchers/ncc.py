"""Non-learned matcher: normalised cross-correlation of the template over the search crop.

The template (exactly the target box, no context: context lets background dominate plain
NCC, SPEC.md "Measured so far") is resampled to 32×32 and the search crop (2× the target)
to 64×64, so both have the same pixel scale. The "valid" correlation gives 33×33 offsets
covering the middle half of the search crop, resampled to the common 31×31 map.
Correlation is done with FFTs, which vmap well (a per-pair convolution with the template
as kernel does not, on CPU).
"""
from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from rdt_jax.matchers.base import Matcher


class NCCTemplate(NamedTuple):
    spec: jax.Array      # (S, S//2+1) complex: FFT of the zero-mean template, zero-padded
    norm: jax.Array      # () ||template - mean||


class NCCSearch(NamedTuple):
    spec: jax.Array      # (S, S//2+1) complex: FFT of the search crop (channels summed later)
    local_ss: jax.Array  # (V, V) sum of squared deviations under each template window


def _gray(x):
    # luminance keeps NCC cheap; colour adds little for a zero-mean correlation
    return x @ jnp.asarray([0.299, 0.587, 0.114], x.dtype)


@dataclasses.dataclass(frozen=True)
class NCCMatcher(Matcher):
    name: str = "ncc"
    template_size: int = 32
    search_size: int = 64
    map_size: int = 31
    template_context: float = 0.0
    search_factor: float = 2.0
    map_span: float = 0.5
    learned: bool = False

    def embed_template(self, params, template, train=False, rng=None) -> NCCTemplate:
        t = _gray(template)
        t = t - t.mean()
        s = self.search_size
        pad = jnp.zeros((s, s), t.dtype).at[: t.shape[0], : t.shape[1]].set(t)
        return NCCTemplate(jnp.fft.rfft2(pad), jnp.sqrt((t * t).sum()) + 1e-6)

    def embed_search(self, params, search, train=False, rng=None) -> NCCSearch:
        # centred on the crop's mean: the template is zero-mean, so the correlation is the
        # same, and the window variance below (s2 - s1²/n) keeps its precision in bright,
        # low-contrast windows (raw 0-255 grey values lost up to 0.05 of ncc there)
        x = _gray(search)
        x = x - x.mean()
        k = self.template_size
        n = float(k * k)

        def box_sum(a):
            c = jnp.pad(jnp.cumsum(jnp.cumsum(a, 0), 1), ((1, 0), (1, 0)))
            return c[k:, k:] - c[:-k, k:] - c[k:, :-k] + c[:-k, :-k]

        s1, s2 = box_sum(x), box_sum(x * x)
        ss = jnp.maximum(s2 - s1 * s1 / n, 0.0)
        return NCCSearch(jnp.fft.rfft2(x), ss)

    def head(self, params, t_emb: NCCTemplate, s_emb: NCCSearch, train=False, rng=None):
        s = self.search_size
        v = s - self.template_size + 1
        corr = jnp.fft.irfft2(s_emb.spec * jnp.conj(t_emb.spec), s=(s, s))[:v, :v]
        # template is zero-mean, so sum(x * t) already equals sum((x - mean_x) * t)
        # a flat window (std < 1 grey level: constant frames, mean-colour padding) has no
        # texture to match; float32 round-off there otherwise gives |ncc| >= 1
        # a flat template (std < 1 grey level: a saturated patch, a letterbox bar) likewise
        # matches nothing: round-off in t - mean would otherwise saturate its whole map
        flat = (s_emb.local_ss < float(self.template_size ** 2)) | \
            (t_emb.norm * t_emb.norm < float(self.template_size ** 2))
        ncc = jnp.where(flat, 0.0, corr / (t_emb.norm * jnp.sqrt(s_emb.local_ss) + 1e-3))
        conf = jnp.clip(0.5 * (ncc + 1.0), 0.0, 1.0)
        return jax.image.resize(conf, (self.map_size, self.map_size), "linear")
