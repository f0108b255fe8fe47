"""The one exception type the command line turns into a one-line message."""


class VmjError(Exception):
    """A user-facing error: bad input, bad arguments, an impossible request.

    The CLI prints ``vmj: error: <message>`` on stderr and exits with code 2.
    """
