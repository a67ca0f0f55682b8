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


class ConfigError(GatewayError, ValueError):
    """The gateway's configuration is invalid; the message names the key and where it came from.

    Example scenarios: ``--rate 0``; ``CLUTCH_GATEWAY_TIMEOUT_PERIODS=five``; an unknown
    key in the TOML file; ``--estimator A=iss`` for an observer that serves clutch B only.
    """


class BusError(GatewayError, OSError):
    """The CAN bus cannot be opened.

    Example scenarios: ``--interface socketcan`` on a kernel without SocketCAN; a channel
    that does not exist; an interface whose driver is not installed.
    """


class EstimatorError(GatewayError, ArithmeticError):
    """An estimator's state has become unusable.

    Example scenarios: a filter covariance with NaN entries after a divergence. The
    gateway marks that clutch invalid and keeps the other one running.
    """
