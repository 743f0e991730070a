"""Seconds-long smoke run on two synthetic sequences, ``syn1`` and ``syn2`` under ``--data``
(used by the tests, which write them; ``make smoke`` writes them and runs this config)."""
from experiments.configs import policy


def get_config():
    c = policy.get_config()
    c.episodes = 4
    c.batch = 2
    c.min_len = 10
    c.max_len = 20
    c.interval = 5
    c.replay_success = 50
    c.replay_failure = 50
    c.replay_samples = 4
    c.canvas = (128, 96)
    c.ckpt_every = 1
    c.snapshot_every = 1
    c.train_sequences = ("syn1", "syn2")
    return c
