"""The README's Python examples run as written, on a small synthetic clip (the names they
leave to the reader, ``image``, ``frames``, ``first_box`` ..., are bound to its frames)."""
import re
from pathlib import Path

import numpy as np
import pytest

from rdt_jax import matchers, synthetic

README = Path(__file__).resolve().parents[1] / "README.md"


def python_blocks():
    return re.findall(r"```python\n(.*?)```", README.read_text(), re.S)


def test_the_readme_has_its_three_python_examples():
    assert len(python_blocks()) == 3       # the API, several targets, adding a matcher


@pytest.mark.parametrize("k", range(3))
def test_readme_python_example_runs(k, monkeypatch):
    monkeypatch.setattr(matchers, "_REGISTRY", dict(matchers._REGISTRY))   # "toy" stays here
    seq = synthetic.make_sequence(3, n_frames=4, size=(160, 120), target_size=(24, 24))
    frames = [seq.frame(i) for i in range(len(seq))]
    x, y, w, h = seq.gt[0]
    ns = dict(image=frames[0], next_image=frames[1], frames=frames, first_box=seq.gt[0],
              x=x, y=y, w=w, h=h, x2=x + 40, y2=y + 20, w2=w, h2=h,
              x3=x + 20, y3=y + 40, w3=w, h3=h)
    exec(compile(python_blocks()[k], f"README.md, python example {k + 1}", "exec"), ns)
    if "boxes" in ns:
        assert np.all(np.isfinite(ns["boxes"]))
    if "mt" in ns:
        assert ns["mt"].ids == (1, 2) and ns["new_id"] == 2
