"""Errors with one-line messages (the CLI prints them and exits 2)."""


class InputError(ValueError):
    """Bad user input: an image, a box, a weights file, a path."""
