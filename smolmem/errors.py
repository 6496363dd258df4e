"""The one exception type for mistakes a user can fix; the CLI prints its message as a single line."""


class SmolMemError(ValueError):
    """A user-facing error: the message says what is wrong and how to fix it."""
