"""The paper's setting: 50,000 episodes (everything else as policy.py)."""
from experiments.configs import policy


def get_config():
    c = policy.get_config()
    c.episodes = 50_000
    return c
