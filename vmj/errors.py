"""The exceptions of vmj: every layer below the CLI raises these, the CLI prints one line."""

from __future__ import annotations

from typing import Any

__all__ = ["NotFittedError", "ParameterError", "VmjError"]


class VmjError(ValueError):
    """A user-facing error: bad input, bad arguments, an impossible request.

    A ``ValueError`` (the convention of numerical Python libraries), so library users
    can catch it as such.  The CLI prints ``vmj: error: <message>`` on stderr and
    exits with code 2.
    """


class ParameterError(VmjError):
    """A parameter broke its rule (:mod:`vmj.params`).

    ``param`` is the library's name of the parameter (``max_iter``); the CLI names
    the option instead (``--max-iter``) through :meth:`message_for`.
    """

    def __init__(self, param: str, value: Any, expected: str) -> None:
        self.param = param
        self.value = value
        self.expected = expected
        super().__init__(self.message_for(param))

    def message_for(self, name: str) -> str:
        """The message with the parameter called ``name``."""
        return f"{name} must be {self.expected}, got {self.value!r}"


class NotFittedError(VmjError, AttributeError):
    """An estimator used before it has a memory (``fit`` or ``partial_fit`` first).

    A ``ValueError`` and an ``AttributeError``, as scikit-learn's ``NotFittedError``;
    when scikit-learn is loaded the error raised is also an instance of scikit-learn's.
    """
