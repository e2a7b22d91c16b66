"""The one exception type that the command line reports as a single clear line."""


class GapError(Exception):
    """A user-facing error: bad input, a missing or corrupt file, an unknown name."""
