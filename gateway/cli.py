"""``clutch-gateway``: the gateway's command line.

Thin: each command merges its options into the configuration
(:func:`clutch_gateway.gateway.config.load_config`: options > ``CLUTCH_GATEWAY_*`` environment >
``--config`` file > defaults), calls a pure function of the package and prints its
summary. Errors a user can cause end with one ``error: ...`` line and exit status 1
(2 for malformed arguments, as argparse does); ``--debug`` shows the traceback.

Results (tables, counts, the files written) go to stdout; diagnostics go through
:mod:`logging` to stderr, one ``level: message`` line each (notes bare), with the time
and logger at ``--log-level DEBUG``. Under systemd (``JOURNAL_STREAM`` set) lines carry
journald's ``<N>`` priority prefix and no time, which journald adds itself. ``replay``
and each ``--compare`` run show a progress bar on stderr when it is a terminal (not with
``--quiet``).
Ctrl-C in ``replay`` stops at the next frame with the output log closed and complete, one
line saying where, and exit status 130. When stdout is closed early (``| head``), the
files asked for are already written (results are printed last) and the command ends
quietly with status 141, as a tool killed by SIGPIPE would.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import signal
import threading
from collections.abc import Sequence
from pathlib import Path
from types import FrameType, MappingProxyType
from typing import TYPE_CHECKING, Any

from clutch_gateway.dbc import load_database
from clutch_gateway.dbc.cli import (
    EXIT_INTERRUPTED,
    CommandParser,
    add_command,
    check_output,
    interruptible,
    progress,
    run_main,
    tool_parser,
)
from clutch_gateway.gateway.errors import GatewayError

# The estimators (filterpy, scipy, matplotlib) take a second to import on a PC and far
# longer on a small target, python-can, cantools and numpy a few tenths: only the
# commands that use them import them, and parsing the arguments imports none.
if TYPE_CHECKING:
    from cantools.database.can import Database

    from clutch_gateway.gateway.config import GatewayConfig
    from clutch_gateway.gateway.core import GatewayCore, GatewayCounts
    from clutch_gateway.gateway.live import LoopObserver
    from clutch_gateway.gateway.replay import ReplayResult

_LOG_FORMATS = ".log .asc .blf .csv .trc ..."
#: Entry point group through which a rig emulator offers ``clutch-gateway demo``.
DEMO_ENTRY_POINTS = "clutch_gateway.demo"
#: The loggers ``--log-level`` applies to (the demo's rig side logs under ``hil``).
_LOGGERS = ("clutch_gateway.gateway", "clutch_gateway.hil")
#: Progress of a replay: seconds of log done, the end unknown to a streamed reader.
_BAR = "{desc}: {n:.1f} s of log [{elapsed}, {rate_fmt}]"

log = logging.getLogger(__name__)


class _HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Examples in the epilog kept as written; ``--estimator`` and ``--compare`` list the registry.

    The registry is read only when help is shown. Its built-in table lists the
    estimators without importing them (filterpy, scipy, numba); an estimator another
    package registers by entry point is imported to describe itself, which a command
    that does not show help should not pay for.
    """

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = super()._get_help_string(action)
        if text is not None and action.dest in ("estimator", "compare"):
            from clutch_gateway.gateway import estimators

            listing = "; ".join(
                f"{s.name} (clutch {'/'.join(sorted(s.clutches))}): {s.description}"
                for s in estimators.registered().values()
            )
            text = f"{text}. Registered: {listing}".replace("%", "%%")
        return text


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
    _add_control_argument(p)


def _add_control_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--control",
        default=None,
        metavar="TRAJECTORY",
        help="track this clutch-pressure trajectory on the estimates and send TCU_SolenoidCommand: "
        "a shipped one (engage-disengage, shift-1-2) or a TOML file (docs/control.md)",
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
        help="break the report down by the [phases] table of this file (log time); needs --report",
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
    parser, common, sub = tool_parser("clutch-gateway", "Clutch-pressure gateway (TCU role).")

    p_check = add_command(
        sub,
        "check",
        "decode a CAN log with the DBC, verify every frame's CRC and counter",
        "clutch-gateway check capture.log",
        common,
        formatter_class=_HelpFormatter,
    )
    p_check.add_argument("log", type=Path, help=f"log in any format python-can reads ({_LOG_FORMATS})")
    _add_log_channel_argument(p_check, "check")
    p_check.add_argument(
        "--no-period-check",
        action="store_true",
        help="show the periods without judging them against the DBC (a capture of a loop that skipped ticks)",
    )
    p_check.set_defaults(func=_cmd_check)

    p_run = add_command(
        sub,
        "run",
        "run the gateway on a live python-can bus until SIGINT/SIGTERM",
        "clutch-gateway run --interface socketcan --channel vcan0 --estimator A=ukf,B=iss",
        common,
        formatter_class=_HelpFormatter,
    )
    # python-can's own bus options (can.cli), for the parser only: interface, channel and
    # bitrate then take the gateway's precedence (CLI > CLUTCH_GATEWAY_* > --config >
    # python-can's configuration, clutch_gateway.gateway.live.bus_config), which can.cli's
    # create_bus_from_namespace (CLI > python-can's configuration) does not know; the
    # rest (--fd, --timing, --bus-kwargs ...) goes to the bus as given. Added when `run`
    # is parsed or its help shown: they import python-can.
    assert isinstance(p_run, CommandParser)
    p_run.defer(_add_bus_arguments)
    p_run.set_defaults(func=_cmd_run)
    p_run.add_argument(
        "--metrics",
        type=_metrics_address,
        default=None,
        metavar="HOST:PORT",
        help="serve Prometheus metrics on http://HOST:PORT/metrics, e.g. 127.0.0.1:9108 "
        "(needs the [metrics] extra)",
    )
    _add_config_arguments(p_run)
    p_run.add_argument(
        "--pace",
        type=float,
        default=None,
        metavar="F",
        help="simulation pacing: F simulated s per wall s, 0 < F <= 1 (default 1, real time); the loop, "
        "its periods and input timeouts run on simulated time, 1/F times slower, for a machine that "
        "cannot keep the rate; the summary's times are simulated",
    )

    p_replay = add_command(
        sub,
        "replay",
        "run the gateway over a CAN log on log time, as fast as it goes",
        "clutch-gateway replay shift.log --estimator B=iss --report report.json --compare valve,smo",
        common,
        formatter_class=_HelpFormatter,
    )
    _add_replay_arguments(p_replay)
    p_replay.set_defaults(func=_cmd_replay)

    p_demo = add_command(
        sub,
        "demo",
        "the embedded default: rig emulator and gateway in one process, frames handed over in memory",
        "clutch-gateway demo --duration 10 --out demo-out",
        common,
        formatter_class=_HelpFormatter,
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
    p_demo.add_argument(
        "--scenario", default=None, help="rig scenario (default shift-1-2; step with --control)"
    )
    _add_control_argument(p_demo)
    p_demo.add_argument(
        "--plot",
        type=Path,
        default=None,
        metavar="P.png",
        help="with --control: the tracking figure (the UKF paper's Fig. 12): target, PS3 and the estimate "
        "with its 2-std band per clutch, engaging and disengaging",
    )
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
    rig = p_demo.add_argument_group(
        "the demo rig's effects and driving condition",
        "as clutch-plant record's (docs/rig-realism.md); precedence: these options, then the "
        "CLUTCH_PLANT_* variables, then the scenario's [condition] table",
    )
    which = rig.add_mutually_exclusive_group()
    which.add_argument("--ideal", action="store_true", help="the ideal rig: no effects")
    which.add_argument("--without", metavar="EFFECT[,EFFECT]", help="switch these effects off")
    rig.add_argument("--condition", metavar="NAME", help="driving condition: nominal or off-nominal")
    rig.add_argument("--vehicle-mass", type=float, metavar="KG", help="vehicle mass, kg")
    rig.add_argument("--grade", type=float, metavar="DEG", help="road grade added to the scenario's, degrees")
    rig.add_argument("--engine-torque-scale", type=float, metavar="F", help="factor on the engine map")
    p_demo.set_defaults(func=_cmd_demo)
    return parser


def _add_bus_arguments(p: argparse.ArgumentParser) -> None:
    import can.cli

    can.cli.add_bus_arguments(p)


def _metrics_address(text: str) -> tuple[str, int]:
    # Parsed without importing the optional client: a malformed address is argparse's
    # error (exit 2), a missing client the command's.
    host, sep, port = text.rpartition(":")
    host = host.removeprefix("[").removesuffix("]")
    if not sep or not host or not port.isdigit() or int(port) > 65535:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT (e.g. 127.0.0.1:9108), got {text!r}")
    return host, int(port)


def _config(args: argparse.Namespace, keys: Sequence[str]) -> GatewayConfig:
    from clutch_gateway.gateway.config import load_config

    options = {"rate_hz": args.rate, "estimator": args.estimator, "control": args.control}
    # python-can's bus options are absent from ``args`` when not given (can.cli).
    options.update({k: getattr(args, k, None) for k in keys})
    return load_config(options, os.environ, args.config)


def _cmd_check(args: argparse.Namespace) -> int:
    from clutch_gateway.gateway.logcheck import check_log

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


def _observers(args: argparse.Namespace, bus_args: dict[str, object], estimators: str) -> list[LoopObserver]:
    """systemd's notifications when run by it, the metrics server when asked for."""
    from clutch_gateway.gateway.sdnotify import ServiceNotifier

    observers: list[LoopObserver] = []
    if args.metrics is not None:
        try:
            from clutch_gateway.gateway.metrics import MetricsExporter
        except ModuleNotFoundError as err:
            if err.name != "prometheus_client":
                raise
            raise GatewayError(
                "--metrics needs prometheus-client: pip install 'clutch-gateway[metrics]'"
            ) from err
        info = {"interface": str(bus_args["interface"]), "channel": str(bus_args["channel"]),
                "estimators": estimators}
        exporter = MetricsExporter(info)
        exporter.serve(*args.metrics)
        observers.append(exporter)
    try:
        notifier = ServiceNotifier.from_environ(os.environ, os.getpid())
    except GatewayError:
        _close(observers)
        raise
    if notifier is not None:
        observers.append(notifier)
    return observers


def _close(observers: Sequence[LoopObserver]) -> None:
    for observer in observers:
        close = getattr(observer, "close", None)
        if close is not None:
            close()


def _bus_extras(args: argparse.Namespace) -> dict[str, Any]:
    """python-can's bus options other than interface, channel and bitrate, as given."""
    extra = {k: getattr(args, k) for k in ("fd", "data_bitrate", "timing") if k in args}
    extra.update(getattr(args, "bus_kwargs", {}))
    return extra


def _cmd_run(args: argparse.Namespace) -> int:
    from clutch_gateway.dbc.ticker import REAL_TIME, describe_pace
    from clutch_gateway.gateway.core import GatewayCore
    from clutch_gateway.gateway.live import bus_config, open_bus, run_gateway

    config = _config(args, ("interface", "channel", "bitrate", "pace"))
    extra = _bus_extras(args)
    bus_args = bus_config(config, extra)
    db = load_database()
    _warm_up(db, [config])
    core = GatewayCore(db, config, channel=str(bus_args["channel"]))
    stop = threading.Event()

    def _stop(signum: int, _frame: FrameType | None) -> None:
        stop.set()

    estimators = ", ".join(f"{c}={n}" for c, n in config.estimators.items())
    observers = _observers(args, bus_args, estimators.replace(" ", ""))
    try:
        bus = open_bus(config, db, extra)
    except GatewayError:
        _close(observers)
        raise
    previous = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        where = f"{bus_args['interface']}:{bus_args['channel']}"
        control = f"; tracking {config.control}, sending TCU_SolenoidCommand" if config.control else ""
        paced = f"; {describe_pace(config.pace)}" if config.pace != REAL_TIME else ""
        print(f"gateway on {where} at {config.rate_hz:g} Hz ({estimators}{control}){paced}", flush=True)
        s = run_gateway(core, bus, stop=stop, report=log.warning, observers=observers)
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        bus.shutdown()
        _close(observers)
    p50, p99, worst = s.percentiles()
    w50, w99, wmax = s.wall_work()
    print(
        f"ran {s.ticks} ticks, skipped {s.overruns} (overruns); received {s.frames_received} frames, "
        f"sent {s.frames_sent}; send errors {s.send_errors}, receive errors {s.receive_errors}, "
        f"kernel drops {'n/a' if s.kernel_drops is None else s.kernel_drops}; "
        f"lateness p50 {p50 * 1e6:.0f} us, p99 {p99 * 1e6:.0f} us, max {worst * 1e6:.0f} us"
        f"{' (simulated time)' if config.pace != REAL_TIME else ''}; work per tick p50 {w50 * 1e6:.0f} us, "
        f"p99 {w99 * 1e6:.0f} us, max {wmax * 1e6:.0f} us of wall time"
    )
    print(_counts_line(s.counts))
    b = s.bus_errors
    if b.frames:
        classes = ", ".join(f"{name} {n}" for name, n in b.classes.items() if n)
        print(
            f"CAN error frames {b.frames} ({classes}); bus-off {b.bus_off}, "
            f"error-passive {b.error_passive}, error-warning {b.error_warning}; controller {b.state.value}"
        )
    for clutch, fault in core.faults.items():
        log.warning("clutch %s: estimator out of service after %s", clutch, fault)
    return 0


def _cmd_replay(args: argparse.Namespace) -> int:
    from clutch_gateway.gateway.replay import replay

    config = _config(args, ("skip_bad",))
    phases = _check_replay_outputs(args, config)
    # One parse of the contract for the warm-up and every replay of the command.
    db = load_database()
    _warm_up(db, [config, *_compare_configs(config, args.compare or "").values()])
    # A closed-loop replay with --report keeps the controller's steps for the tracking figures.
    core = _control_core(db, config) if config.control is not None and args.report else None
    with interruptible() as stop:
        with progress(args.quiet, f"replay {args.log.name}", _BAR) as update:
            # The series (some 84 bytes a tick) are kept only for what reads them.
            result = replay(
                args.log,
                args.out,
                config,
                db=db,
                core=core,
                channel=args.channel,
                stop=stop,
                progress=update,
                series=bool(args.report or args.compare or args.plot),
            )
        if result.interrupted:
            kept = f"partial output kept in {args.out} ({result.frames_in + result.frames_out} frames)"
            log.warning(
                "interrupted at log time %.6f s (%.3f s into %s); %s; no report or plot written",
                result.end,
                result.end - result.start,
                args.log,
                kept if args.out else "no output file was asked for",
            )
            return EXIT_INTERRUPTED
        from clutch_gateway.gateway.report import replay_warnings

        for warning in replay_warnings(result):
            log.warning("%s", warning)
        doc = _report(args, db, config, result, phases, stop) if args.report or args.compare else None
        if doc is None and (args.report or args.compare):
            return EXIT_INTERRUPTED
        if doc is not None and core is not None:
            doc["control"] = _control_section(core, result)
    # Files first: a reader that closes stdout early (| head) must not cost them.
    if args.report and doc is not None:
        from clutch_gateway.gateway.report import write_report

        write_report(args.report, doc)
    if args.plot:
        from clutch_gateway.gateway.report import plot_replay

        plot_replay(args.plot, result, phases=phases)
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
    if doc is not None:
        _print_report(doc)
        if "control" in doc:
            from clutch_gateway.gateway.control.metrics import summary_lines

            for line in summary_lines(doc["control"]["clutches"]):
                print(line)
    if args.report:
        print(f"report -> {args.report}")
    if args.plot:
        print(f"plot -> {args.plot}")
    return 0


def _control_core(db: Database, config: GatewayConfig) -> GatewayCore:
    """A core whose controller keeps its history (the report's tracking figures)."""
    from clutch_gateway.gateway.control.controller import build_controller
    from clutch_gateway.gateway.control.trajectory import load_trajectory
    from clutch_gateway.gateway.core import GatewayCore

    assert config.control is not None
    controller = build_controller(load_trajectory(config.control), config.rate_hz, keep_history=True)
    return GatewayCore(db, config, controller=controller)


def _control_section(core: GatewayCore, result: ReplayResult) -> dict[str, Any]:
    """The report's ``control`` section: the tracking figures of a closed-loop replay."""
    from clutch_gateway.gateway.control.metrics import tracking_metrics

    controller = core.controller
    assert controller is not None and controller.history is not None
    metrics = tracking_metrics(
        controller.trajectory,
        controller.history,
        {c: s.ps3 for c, s in result.series.items()},
        {c: s.pressure for c, s in result.series.items()},
    )
    return {"trajectory": result.config.control, "clutches": metrics}


def _check_plot_format(path: Path) -> None:
    """Refuse a ``--plot`` file whose suffix names a format matplotlib does not write."""
    if not path.suffix:
        return
    from matplotlib.backend_bases import FigureCanvasBase

    formats = FigureCanvasBase.get_supported_filetypes()
    if path.suffix[1:].lower() not in formats:
        raise GatewayError(
            f"--plot {path}: matplotlib writes no {path.suffix!r} images "
            f"(formats: {' '.join(sorted(formats))})"
        )


def _check_replay_outputs(
    args: argparse.Namespace, config: GatewayConfig
) -> dict[str, tuple[float, float]] | None:
    """Refuse, before the replay runs, every option that would only fail after it; the phases."""
    for option, path in (("--report", args.report), ("--plot", args.plot)):
        if path is not None:
            check_output(option, path, GatewayError)
    if args.plot is not None:
        _check_plot_format(args.plot)
    _compare_configs(config, args.compare or "")
    if args.phases is None:
        return None
    from clutch_gateway.gateway.report import read_phases

    phases = read_phases(args.phases)
    if not args.report:
        raise GatewayError(
            f"--phases {args.phases}: the phase breakdown goes into the report; add --report FILE"
        )
    return phases


def _warm_up(db: Database, configs: Sequence[GatewayConfig]) -> None:
    """Load the compiled code of every estimator ``configs`` use; on a first run compile it, with a note."""
    from clutch_gateway.dbc.compiled import warm_up
    from clutch_gateway.dbc.kernels import load_ahead_of_time
    from clutch_gateway.gateway.live import warm_up_core

    # Before anything is built: each estimator and transmitter takes its kernel then.
    load_ahead_of_time(log)
    with warm_up(("gateway",), "the estimators", log):
        for config in configs:
            warm_up_core(db, config)


def _cmd_demo(args: argparse.Namespace) -> int:
    from importlib.metadata import entry_points

    # The demo needs a rig, and the gateway must not import one: the rig emulator's
    # distribution plugs its harness in through this entry point.
    found = entry_points(group=DEMO_ENTRY_POINTS)
    if not found:
        raise GatewayError(
            f"no rig emulator is installed for the demo (entry point group {DEMO_ENTRY_POINTS})"
        )
    if args.plot is not None:
        if args.control is None:
            raise GatewayError(f"--plot {args.plot}: the tracking figure needs --control TRAJECTORY")
        check_output("--plot", args.plot, GatewayError)
        _check_plot_format(args.plot)
    demo = next(iter(found)).load()
    status: int = demo(
        duration=args.duration,
        out_dir=args.out,
        scenario=args.scenario,
        estimator=args.estimator,
        seed=args.seed,
        mismatch=args.mismatch,
        faults=tuple(args.fault),
        ideal=args.ideal,
        without=args.without,
        condition=args.condition,
        vehicle_mass=args.vehicle_mass,
        grade=args.grade,
        engine_torque_scale=args.engine_torque_scale,
        **({"control": args.control} if args.control is not None else {}),
        **({"plot": args.plot} if args.plot is not None else {}),
    )
    return status


def _compare_configs(config: GatewayConfig, names: str) -> dict[str, GatewayConfig]:
    from clutch_gateway.gateway import estimators

    out = {}
    for name in filter(None, (n.strip() for n in names.split(","))):
        spec = estimators.lookup(name)
        if spec is None:
            raise GatewayError(f"--compare: unknown estimator {name!r}")
        chosen = {c: (name if c in spec.clutches else e) for c, e in config.estimators.items()}
        out[name] = dataclasses.replace(config, estimators=MappingProxyType(chosen))
    return out


def _report(
    args: argparse.Namespace,
    db: Database,
    config: GatewayConfig,
    result: ReplayResult,
    phases: dict[str, tuple[float, float]] | None,
    stop: threading.Event,
) -> dict[str, Any] | None:
    """The report document of ``result`` and the ``--compare`` replays; None if one was interrupted."""
    from clutch_gateway.gateway.replay import replay
    from clutch_gateway.gateway.report import report_document

    label = ",".join(f"{c}={e}" for c, e in config.estimators.items())
    results = {label: result}
    for name, cfg in _compare_configs(config, args.compare or "").items():
        log.info("replaying %s with %s for --compare", args.log, name)
        with progress(args.quiet, f"compare {name}", _BAR) as update:
            results[name] = replay(
                args.log, None, cfg, db=db, channel=args.channel, stop=stop, progress=update
            )
        if results[name].interrupted:
            log.warning(
                "interrupted in the --compare replay with %s at log time %.6f s; %sno report or plot written",
                name,
                results[name].end,
                f"{args.out} is complete; " if args.out else "",
            )
            return None
    doc: dict[str, Any] = report_document(results, phases)
    return doc


def _print_report(doc: dict[str, Any]) -> None:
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


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``clutch-gateway``; returns the exit status."""
    return run_main(argv, build_parser, errors=(GatewayError,), loggers=_LOGGERS, log=log)
