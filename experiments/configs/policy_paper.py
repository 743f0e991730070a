"""The paper's setting: 50,000 episodes (everything else as policy.py)."""
from experiments.configs import policy


def get_config():
    c = policy.get_config()
    c.episodes = 50_000
    c.snapshot_every = 250      # a weights file every 2,000 episodes
    return c
