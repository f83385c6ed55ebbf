"""The sweep package's error for input it cannot run."""


class SweepError(ValueError):
    """A sweep file that cannot be run as written."""
