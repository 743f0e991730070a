"""The paper's Siamese matching network ("YCNN", Table 1 of the paper; SPEC.md).

Flax Linen, chosen deliberately: Linen keeps parameters as an explicit pytree outside
the module, so the matching functions stay pure (``params`` in, map out) and compose
with ``jit``/``vmap``/``grad`` and Orbax without the object state of NNX.

Shared branch (both inputs, same weights), SAME padding:
  conv 7×7/3, 16 → maxpool 2 → ReLU → conv 3×3, 32 → maxpool 2 → ReLU → conv 3×3, 64
  → maxpool 2 → ReLU;  skip: conv 1×1, 4 on the first (pooled, ReLU'd) layer → ReLU.
Head: concat(template feats ‖ search feats ‖ template skip ‖ search skip)
  → fc 2048 → ReLU → fc 2048 → ReLU → fc 961 → sigmoid → 31×31.
Dropout (rate 0.2, i.e. keep 0.8) after both hidden fc layers in training.

The first fc layer is linear in the concatenation, so it splits exactly into a template
part (computed once per template: ``embed_template``) and a search part
(``embed_search``); ``head`` adds them and runs the rest. That is where almost all of
the 13.8 M parameters sit.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Tuple

import flax.linen as nn
import jax
import jax.numpy as jnp

from rdt_jax.matchers.base import Matcher

HIDDEN = 2048
MAP = 31


class Branch(nn.Module):
    """Shared convolutional branch: ``(S, S, 3)`` -> (features, skip features)."""

    @nn.compact
    def __call__(self, x) -> Tuple[jax.Array, jax.Array]:
        x = nn.Conv(16, (7, 7), strides=(3, 3), padding="SAME", name="conv1")(x)
        x = nn.relu(nn.max_pool(x, (2, 2), (2, 2)))
        skip = nn.relu(nn.Conv(4, (1, 1), name="skip")(x))
        x = nn.Conv(32, (3, 3), padding="SAME", name="conv2")(x)
        x = nn.relu(nn.max_pool(x, (2, 2), (2, 2)))
        x = nn.Conv(64, (3, 3), padding="SAME", name="conv3")(x)
        x = nn.relu(nn.max_pool(x, (2, 2), (2, 2)))
        return x, skip


def branch_shapes(size: int) -> Tuple[Tuple[int, ...], Tuple[int, ...]]:
    """Feature and skip shapes of the branch for a ``size``×``size`` input (SAME padding)."""
    a = -(-size // 3) // 2          # conv /3 (ceil), pool /2 (floor)
    b = a // 2
    c = b // 2
    return (c, c, 64), (a, a, 4)


def _n(shape):
    out = 1
    for s in shape:
        out *= s
    return out


class YCNN(nn.Module):
    """Unsplit network ``(template (48,48,3), search (120,120,3)) -> logits (31, 31)``.

    ``embed_template``/``embed_search``/``head_logits`` are the split form (call them
    through ``apply(..., method=...)``); ``__call__`` composes them.
    """

    template_size: int = 48
    search_size: int = 120
    dropout_rate: float = 0.2

    def setup(self):
        self.branch = Branch()
        ft, st = branch_shapes(self.template_size)
        fs, ss = branch_shapes(self.search_size)
        self.n_tf, self.n_ts, self.n_sf, self.n_ss = _n(ft), _n(st), _n(fs), _n(ss)
        n_in = self.n_tf + self.n_sf + self.n_ts + self.n_ss
        init = nn.initializers.lecun_normal()
        # fc1 stored as one (n_in, 2048) kernel in the paper's concat order
        self.fc1_kernel = self.param("fc1_kernel", init, (n_in, HIDDEN))
        self.fc1_bias = self.param("fc1_bias", nn.initializers.zeros, (HIDDEN,))
        self.fc2 = nn.Dense(HIDDEN)
        self.fc3 = nn.Dense(MAP * MAP)
        self.drop = nn.Dropout(self.dropout_rate)

    def _rows(self):
        a = self.n_tf
        b = a + self.n_sf
        c = b + self.n_ts
        return (0, a), (a, b), (b, c), (c, c + self.n_ss)

    def embed_template(self, template):
        f, s = self.branch(template[None] / 255.0 - 0.5)
        (t0, t1), _, (k0, k1), _ = self._rows()
        w = self.fc1_kernel
        return f.reshape(-1) @ w[t0:t1] + s.reshape(-1) @ w[k0:k1]

    def embed_search(self, search):
        f, s = self.branch(search[None] / 255.0 - 0.5)
        _, (t0, t1), _, (k0, k1) = self._rows()
        w = self.fc1_kernel
        return f.reshape(-1) @ w[t0:t1] + s.reshape(-1) @ w[k0:k1]

    def head_logits(self, t_emb, s_emb, train: bool = False):
        h = self.drop(nn.relu(t_emb + s_emb + self.fc1_bias), deterministic=not train)
        h = self.drop(nn.relu(self.fc2(h)), deterministic=not train)
        return self.fc3(h).reshape(MAP, MAP)

    def __call__(self, template, search, train: bool = False):
        return self.head_logits(self.embed_template(template), self.embed_search(search), train)

    def unsplit(self, template, search):
        """Reference forward pass with an explicit concatenation (for the split test)."""
        ft, st = self.branch(template[None] / 255.0 - 0.5)
        fs, ss = self.branch(search[None] / 255.0 - 0.5)
        z = jnp.concatenate([ft.reshape(-1), fs.reshape(-1), st.reshape(-1), ss.reshape(-1)])
        h = nn.relu(z @ self.fc1_kernel + self.fc1_bias)
        h = nn.relu(self.fc2(h))
        return self.fc3(h).reshape(MAP, MAP)


@dataclasses.dataclass(frozen=True)
class YCNNMatcher(Matcher):
    name: str = "ycnn"
    template_size: int = 48
    search_size: int = 120
    map_size: int = 31
    template_context: float = 0.0
    search_factor: float = 2.0
    map_span: float = 1.0
    learned: bool = True
    dropout_rate: float = 0.2

    @property
    def module(self) -> YCNN:
        return YCNN(self.template_size, self.search_size, self.dropout_rate)

    def init_params(self, rng):
        t = jnp.zeros((self.template_size, self.template_size, 3))
        s = jnp.zeros((self.search_size, self.search_size, 3))
        return self.module.init(rng, t, s)["params"]

    def embed_template(self, params, template, train=False, rng=None):
        return self.module.apply({"params": params}, template, method=YCNN.embed_template)

    def embed_search(self, params, search, train=False, rng=None):
        return self.module.apply({"params": params}, search, method=YCNN.embed_search)

    def logits(self, params, t_emb, s_emb, train=False, rng=None):
        rngs = {"dropout": rng} if (train and rng is not None) else {}
        return self.module.apply({"params": params}, t_emb, s_emb, train,
                                 method=YCNN.head_logits, rngs=rngs)

    def head(self, params, t_emb, s_emb, train=False, rng=None):
        return jax.nn.sigmoid(self.logits(params, t_emb, s_emb, train, rng))

    def evaluate_pool(self, params, frame, box, pool, fill, cfg):
        """``Matcher.evaluate_pool``; a pool of one template is evaluated as two copies of
        it on a CPU. With one template XLA:CPU (jax 0.10) compiles the search embedding
        and the fc head into one YNNPACK fusion that runs 3-4x slower than the program
        for two templates (76 against 22 ms here), so ``single`` was the slowest
        variant; the copy's outputs are dropped."""
        n = jax.tree_util.tree_leaves(pool)[0].shape[0]
        if n != 1 or jax.default_backend() != "cpu":
            return super().evaluate_pool(params, frame, box, pool, fill, cfg)
        two = jax.tree_util.tree_map(lambda x: jnp.concatenate([x, x]), pool)
        out = super().evaluate_pool(params, frame, box, two, fill, cfg)
        return jax.tree_util.tree_map(lambda x: x[:1], out)
