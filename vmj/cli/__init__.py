"""The ``vmj`` command line: parse, call the library, print.

One module per command (``collect``, ``corrupt``, ``estimate``, ``report``, ``servo``,
``servo_stats``, ``servo_plot``), each with its own Typer, joined by :mod:`vmj.cli.app`.
:func:`main` is the console entry point (``vmj = "vmj.cli:main"``).
"""

from vmj.cli.app import app, main

__all__ = ["app", "main"]
