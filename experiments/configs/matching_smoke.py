"""Seconds-long run on synthetic data only (used by tests/test_train_matching.py)."""
import importlib.util
from pathlib import Path

_spec = importlib.util.spec_from_file_location("matching_config", Path(__file__).with_name("matching.py"))
matching = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(matching)


def get_config(matcher: str = "xcorr"):
    c = matching.get_config(matcher)
    if matcher == "xcorr":   # a small net of the same geometry: compiles in seconds
        c.matcher_kwargs = {"template_size": 16, "search_size": 32, "channels": (8, 8, 8, 8)}
    c.cache_dir = ""
    c.train_sequences = ()
    c.val_sequences = ()
    c.synthetic_sequences = 3
    c.synthetic_frames = 12
    c.val_synthetic_sequences = 1
    c.extra_stills = False
    c.pairs.p_still = 0.0
    c.batch_size = 8
    c.num_steps = 6
    c.log_every = 2
    c.ckpt_every = 3
    c.val_every = 3
    c.val_batches = 1
    c.track_every = 0
    c.track_at_end = False
    c.track_baseline = False
    c.data_threads = 1
    c.prefetch = 2
    return c
