"""The paper's episode count, 50,000 (everything else as policy.py, including its batch of
8 episodes per update; add ``batch=1`` for the paper's update after every episode)."""
from experiments.configs import policy


def get_config():
    c = policy.get_config()
    c.episodes = 50_000
    c.snapshot_every = 250      # a weights file every 2,000 episodes
    return c
