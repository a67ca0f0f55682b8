"""``clutch-gateway``: the gateway's command line.

Thin: each command merges its options into the configuration
(:func:`gateway.config.load_config`: options > ``CLUTCH_GATEWAY_*`` environment >
``--config`` file > defaults), calls a pure function of the package and prints its
summary. Errors a user can cause end with one ``error: ...`` line and exit status 1
(2 for malformed arguments, as argparse does); ``--debug`` shows the traceback.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from types import FrameType, MappingProxyType
from typing import TYPE_CHECKING

from dbc import load_database
from gateway.errors import GatewayError
from gateway.logcheck import check_log

# The estimators (filterpy, scipy, matplotlib) take a second to import on a PC and far
# longer on a small target: only the commands that run them import them.
if TYPE_CHECKING:
    from gateway.config import GatewayConfig
    from gateway.core import GatewayCounts
    from gateway.replay import ReplayResult

_LOG_FORMATS = ".log .asc .blf .csv .trc ..."
#: Entry point group through which a rig emulator offers ``clutch-gateway demo``.
DEMO_ENTRY_POINTS = "clutch_gateway.demo"


def _add_config_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="FILE",
        help="TOML configuration (default: $CLUTCH_GATEWAY_CONFIG, else none)",
    )
    p.add_argument(
        "--estimator",
        default=None,
        metavar="E",
        help="estimator of both clutches (ukf) or per clutch (A=ukf,B=iss)",
    )
    p.add_argument(
        "--rate", type=float, default=None, metavar="HZ", help="estimator loop rate (default 1000)"
    )


def _add_replay_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", type=Path, help=f"input log in any format python-can reads ({_LOG_FORMATS})")
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="OUT",
        help="write the input frames and the gateway's frames here; format by suffix",
    )
    p.add_argument(
        "--skip-bad",
        action="store_true",
        default=None,
        help="skip and count unreadable log records instead of stopping",
    )
    p.add_argument(
        "--report",
        type=Path,
        default=None,
        metavar="R.json",
        help="write RMS and maximum error against PS3 per clutch (JSON)",
    )
    p.add_argument("--plot", type=Path, default=None, metavar="P.png", help="plot PS3, PS4 and the estimates")
    _add_log_channel_argument(p, "replay")
    p.add_argument(
        "--phases",
        type=Path,
        default=None,
        metavar="SCENARIO.toml",
        help="break the report down by the [phases] table of this file (log time)",
    )
    p.add_argument(
        "--compare",
        default=None,
        metavar="E1,E2",
        help="also replay with these estimators (on every clutch each can serve) for the report",
    )
    _add_config_arguments(p)


def _add_log_channel_argument(p: argparse.ArgumentParser, verb: str) -> None:
    p.add_argument(
        "--channel",
        default=None,
        metavar="CH",
        help=f"{verb} only this channel of the log, as the log names it: the interface of a candump "
        "log (can0), the number in an ASC, BLF or TRC (1, 2, ...); frames on others are counted "
        "and ignored",
    )


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``clutch-gateway``."""
    parser = argparse.ArgumentParser(prog="clutch-gateway", description="Clutch-pressure gateway (TCU role).")
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = parser.add_subparsers(dest="command", required=True)

    p_check = sub.add_parser(
        "check", help="decode a CAN log with the DBC, verify every frame's CRC and counter"
    )
    p_check.add_argument("log", type=Path, help=f"log in any format python-can reads ({_LOG_FORMATS})")
    _add_log_channel_argument(p_check, "check")
    p_check.add_argument(
        "--no-period-check",
        action="store_true",
        help="show the periods without judging them against the DBC (a capture of a loop that skipped ticks)",
    )

    p_run = sub.add_parser("run", help="run the gateway on a live python-can bus until SIGINT/SIGTERM")
    p_run.add_argument("--interface", default=None, help="python-can interface, e.g. socketcan or virtual")
    p_run.add_argument("--channel", default=None, help="python-can channel, e.g. vcan0")
    p_run.add_argument("--bitrate", type=int, default=None, help="bit rate for interfaces that take one")
    _add_config_arguments(p_run)

    p_replay = sub.add_parser("replay", help="run the gateway over a CAN log on log time, as fast as it goes")
    _add_replay_arguments(p_replay)

    p_demo = sub.add_parser(
        "demo", help="the embedded default: rig emulator and gateway in one process on a virtual bus"
    )
    p_demo.add_argument(
        "--duration", type=float, default=10.0, metavar="S", help="seconds to run (default 10)"
    )
    p_demo.add_argument(
        "--out",
        type=Path,
        default=Path("demo-out"),
        metavar="DIR",
        help="where the capture, report and plot go (default ./demo-out)",
    )
    p_demo.add_argument("--scenario", default="shift-1-2", help="rig scenario (default shift-1-2)")
    p_demo.add_argument("--estimator", default=None, metavar="E", help="as for run: ukf, or A=ukf,B=iss")
    p_demo.add_argument("--seed", type=int, default=1, help="rig seed (default 1)")
    p_demo.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="SPEC",
        help="a fault for the rig to inject, as clutch-plant's --fault (repeatable; docs/faults.md)",
    )
    p_demo.add_argument(
        "--mismatch",
        type=float,
        default=0.05,
        metavar="F",
        help="rig model error against the gateway's nominal model (default 0.05)",
    )
    return parser


def _config(args: argparse.Namespace, keys: Sequence[str]) -> GatewayConfig:
    from gateway.config import load_config

    options = {"rate_hz": args.rate, "estimator": args.estimator}
    options.update({k: getattr(args, k) for k in keys})
    return load_config(options, os.environ, args.config)


def _cmd_check(args: argparse.Namespace) -> int:
    result = check_log(load_database(), args.log, channel=args.channel)
    print(
        f"{'message':20s} {'frames':>8s} {'period ms':>10s} {'crc err':>8s} {'cnt err':>8s} {'dec err':>8s}"
    )
    for st in result.messages.values():
        period = f"{st.mean_period * 1e3:.3f}" if st.mean_period is not None else "-"
        print(
            f"{st.name:20s} {st.frames:8d} {period:>10s} {st.crc_errors:8d} "
            f"{st.counter_errors:8d} {st.decode_errors:8d}"
        )
    off = [] if args.no_period_check else result.period_failures
    for st in result.messages.values():
        remark = st.period_remark()
        if remark is None or st.mean_period is None or st.cycle_time is None:
            continue
        if args.no_period_check and st.period_judged:
            remark = "not judged (--no-period-check)"
        print(f"period: {st.name} {st.mean_period * 1e3:.3f} ms, DBC {st.cycle_time * 1e3:g} ms: {remark}")
    channels = (
        f"; channel {result.channel}, frames on other channels {result.other_channels} (ignored)"
        if result.channel is not None
        else ""
    )
    print(
        f"unknown {result.unknown}, error frames {result.error_frames}, "
        f"remote {result.remote_frames}, CAN FD {result.fd_frames}; out of order {result.out_of_order}"
        f"{channels}; periods off {len(off)}; failures {result.failures + len(off)}"
    )
    return 1 if result.failures or off else 0


def _counts_line(c: GatewayCounts) -> str:
    i = c.inputs
    return (
        f"crc errors {i.crc_errors}, counter errors {i.counter_errors}, timeouts {i.timeouts}, "
        f"malformed {i.malformed}; unknown {i.unknown}, not inputs {i.ignored}, "
        f"error frames {i.error_frames}, "
        f"remote {i.remote_frames}, CAN FD {i.fd_frames}; clamped to DBC range {c.range_clamps}, "
        f"to physical range {c.physical_clamps}; estimator errors {c.estimator_errors}, "
        f"rejected outputs {c.rejected_outputs}, covariance repairs {c.covariance_repairs}; "
        f"PS4 samples gated {c.nis_rejections}, NIS alarms (model fallbacks) {c.nis_alarms}, "
        f"re-initialisations {c.reinits}"
    )


def _cmd_run(args: argparse.Namespace) -> int:
    from gateway.core import GatewayCore
    from gateway.live import open_bus, run_live

    config = _config(args, ("interface", "channel", "bitrate"))
    db = load_database()
    core = GatewayCore(db, config, channel=config.channel)
    stop = threading.Event()

    def _stop(signum: int, _frame: FrameType | None) -> None:
        stop.set()

    bus = open_bus(config, db)
    previous = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        estimators = ", ".join(f"{c}={n}" for c, n in config.estimators.items())
        print(
            f"gateway on {config.interface}:{config.channel} at {config.rate_hz:g} Hz ({estimators})",
            flush=True,
        )
        s = run_live(core, bus, stop=stop, report=lambda line: print(line, flush=True))
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        bus.shutdown()
    p50, p99, worst = s.percentiles()
    print(
        f"ran {s.ticks} ticks, skipped {s.overruns} (overruns); received {s.frames_received} frames, "
        f"sent {s.frames_sent}; send errors {s.send_errors}, receive errors {s.receive_errors}, "
        f"kernel drops {'n/a' if s.kernel_drops is None else s.kernel_drops}; "
        f"lateness p50 {p50 * 1e6:.0f} us, p99 {p99 * 1e6:.0f} us, max {worst * 1e6:.0f} us"
    )
    print(_counts_line(s.counts))
    for clutch, fault in core.faults.items():
        print(f"clutch {clutch}: estimator out of service after {fault}")
    return 0


def _cmd_replay(args: argparse.Namespace) -> int:
    from gateway.replay import replay

    config = _config(args, ("skip_bad",))
    result = replay(args.log, args.out, config, channel=args.channel)
    print(
        f"replayed {result.path}: {result.end - result.start:.3f} s of log, {result.frames_in} frames, "
        f"{result.ticks} ticks, {result.frames_out} gateway frames in {result.wall_time:.2f} s "
        f"({result.speed_factor:.1f}x real time)" + (f" -> {result.out_path}" if result.out_path else "")
    )
    if result.bad_records or result.truncated or result.reordered:
        print(
            f"bad records skipped {result.bad_records}"
            + ("; input ended early at one" if result.truncated else "")
            + f"; out of order {result.reordered}"
        )
    if result.channel is not None:
        print(f"channel {result.channel}; frames on other channels {result.other_channels} (ignored)")
    print(_counts_line(result.counts))
    from gateway.report import replay_warnings

    for warning in replay_warnings(result):
        print(f"warning: {warning}", file=sys.stderr)
    if args.report or args.compare:
        _report(args, config, result)
    if args.plot:
        from gateway.report import plot_replay

        plot_replay(args.plot, result)
        print(f"plot -> {args.plot}")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from importlib.metadata import entry_points

    # The demo needs a rig, and the gateway must not import one: the rig emulator's
    # distribution plugs its harness in through this entry point.
    found = entry_points(group=DEMO_ENTRY_POINTS)
    if not found:
        raise GatewayError(
            f"no rig emulator is installed for the demo (entry point group {DEMO_ENTRY_POINTS})"
        )
    demo = next(iter(found)).load()
    status: int = demo(
        duration=args.duration,
        out_dir=args.out,
        scenario=args.scenario,
        estimator=args.estimator,
        seed=args.seed,
        mismatch=args.mismatch,
        faults=tuple(args.fault),
    )
    return status


def _compare_configs(config: GatewayConfig, names: str) -> dict[str, GatewayConfig]:
    from gateway import estimators

    out = {}
    for name in filter(None, (n.strip() for n in names.split(","))):
        spec = estimators.lookup(name)
        if spec is None:
            raise GatewayError(f"--compare: unknown estimator {name!r}")
        chosen = {c: (name if c in spec.clutches else e) for c, e in config.estimators.items()}
        out[name] = dataclasses.replace(config, estimators=MappingProxyType(chosen))
    return out


def _report(args: argparse.Namespace, config: GatewayConfig, result: ReplayResult) -> None:
    from gateway.replay import replay
    from gateway.report import read_phases, report_document, write_report

    phases = read_phases(args.phases) if args.phases else None
    label = ",".join(f"{c}={e}" for c, e in config.estimators.items())
    results = {label: result}
    for name, cfg in _compare_configs(config, args.compare or "").items():
        results[name] = replay(args.log, None, cfg, channel=args.channel)
    doc = report_document(results, phases)
    print(
        f"{'run':18s} {'clutch':6s} {'estimator':9s} {'RMS MPa':>8s} {'max MPa':>8s} "
        f"{'PS4 RMS':>8s} {'PS4 max':>8s}"
    )
    for run, body in doc["runs"].items():
        for clutch, rep in body["clutches"].items():
            e, n = rep["estimate"], rep["naive_ps4"]
            print(
                f"{run:18s} {clutch:6s} {rep['estimator']:9s} {e['rms']:8.4f} {e['max']:8.4f} "
                f"{n['rms']:8.4f} {n['max']:8.4f}"
            )
    if args.report:
        write_report(args.report, doc)
        print(f"report -> {args.report}")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``clutch-gateway``; returns the exit status."""
    args = build_parser().parse_args(argv)
    try:
        if args.command == "check":
            return _cmd_check(args)
        if args.command == "run":
            return _cmd_run(args)
        if args.command == "demo":
            return _cmd_demo(args)
        return _cmd_replay(args)
    except GatewayError as err:
        if args.debug:
            raise
        print(f"error: {err}", file=sys.stderr)
        return 1
