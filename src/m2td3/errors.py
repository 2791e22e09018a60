"""One exception type for every bad input, so the CLI can print it as a single line."""


class M2TD3Error(ValueError):
    """A user-facing error whose message names what is allowed."""
