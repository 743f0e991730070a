"""Errors with one-line messages (the CLI prints them and exits 2)."""


class InputError(ValueError):
    """Bad user input: an image, a box, a weights file, a path."""


class NotInitializedError(InputError, RuntimeError):
    """``update`` before ``init`` (or after an ``init`` that failed): no target is tracked.
    An ``InputError`` as every other misuse is, and a ``RuntimeError`` as it always was."""


class RandomWeightsWarning(UserWarning):
    """A tracker was built with randomly initialised weights (none shipped or given for a
    learned matcher, or no policy for ``rdt``): its boxes mean nothing. ``rdt`` prints the
    same in its "rdt: matcher=..." line and does not repeat it."""


class TrainingDiverged(InputError):
    """A training run's loss or weights stopped being finite (a learning rate too large for
    the data, say). The run stops before saving that step: its last checkpoint and weights
    files stay as they were, and the command exits 2 with one line."""
