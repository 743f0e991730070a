"""rdt-jax: RDT visual tracking (a policy that picks templates) in JAX/Flax."""
from rdt_jax.config import TrackerConfig
from rdt_jax.errors import InputError

__version__ = "0.1.0"


def __getattr__(name):  # lazy, so `import rdt_jax` stays light
    if name == "Tracker":
        from rdt_jax.api import Tracker
        return Tracker
    if name == "MultiTracker":
        from rdt_jax.api import MultiTracker
        return MultiTracker
    if name == "TrackerRDT":
        from rdt_jax.opencv import TrackerRDT
        return TrackerRDT
    raise AttributeError(name)


__all__ = ["Tracker", "MultiTracker", "TrackerConfig", "TrackerRDT", "InputError"]
