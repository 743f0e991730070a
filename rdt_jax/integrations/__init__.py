"""Adapters for other people's tools; each imports its toolkit lazily.

- ``rdt_jax.integrations.got10k.RDTTracker``: a ``got10k.trackers.Tracker`` (``pip install got10k``).
- ``rdt_jax.integrations.vot``: a TraX server for the VOT toolkit (``pip install vot-trax``),
  registered by ``integrations/vot/trackers.ini``; ``make vot-test`` checks it.
"""
