"""``clutch-gateway``: the gateway's command line.

Today it checks logs against the contract; the estimating daemon joins it next.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from dbc import load_database
from gateway.errors import GatewayError
from gateway.logcheck import check_log


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``clutch-gateway``."""
    parser = argparse.ArgumentParser(prog="clutch-gateway", description="Clutch-pressure gateway (TCU role).")
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = parser.add_subparsers(dest="command", required=True)
    p_check = sub.add_parser("check", help="decode a CAN log with the DBC and verify every frame's CRC and counter")
    p_check.add_argument("log", type=Path, help="log in any format python-can reads (.log .asc .blf .csv .trc ...)")
    return parser


def _cmd_check(log: Path) -> int:
    result = check_log(load_database(), log)
    print(f"{'message':20s} {'frames':>8s} {'period ms':>10s} {'crc err':>8s} {'cnt err':>8s} {'dec err':>8s}")
    for st in result.messages.values():
        period = f"{st.mean_period * 1e3:.3f}" if st.mean_period is not None else "-"
        print(f"{st.name:20s} {st.frames:8d} {period:>10s} {st.crc_errors:8d} "
              f"{st.counter_errors:8d} {st.decode_errors:8d}")
    print(f"unknown {result.unknown}, error frames {result.error_frames}, "
          f"remote {result.remote_frames}, CAN FD {result.fd_frames}; failures {result.failures}")
    return 1 if result.failures else 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``clutch-gateway``; returns the exit status."""
    args = build_parser().parse_args(argv)
    try:
        return _cmd_check(args.log)
    except GatewayError as err:
        if args.debug:
            raise
        print(f"error: {err}", file=sys.stderr)
        return 1
