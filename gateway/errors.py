"""Exceptions of the gateway.

:class:`GatewayError` is the root; the CLI turns any of them into one ``error: ...``
line and a non-zero exit status.
"""

from __future__ import annotations


class GatewayError(Exception):
    """Base class of every error raised by the gateway."""


class LogError(GatewayError, ValueError):
    """A CAN log cannot be opened or holds a line python-can cannot parse.

    Example scenarios: an unknown suffix; a truncated candump line; a file that is gone.
    """
