"""The one exception type the CLI turns into a one-line error and a non-zero exit."""


class PakeError(Exception):
    """A user-facing error: bad input, a refused artifact, a misconfiguration.

    The message is printed on one line, so it must name the file, flag or artifact and what
    was expected.
    """
