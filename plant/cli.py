"""``clutch-plant``: the rig emulator's command line.

Thin: every command parses its arguments, calls a pure function of the package and
prints its summary. Errors a user can cause end with one ``error: ...`` line and exit
status 1 (2 for malformed arguments, as argparse does); ``--debug`` shows the traceback.

Results go to stdout, diagnostics through :mod:`logging` to stderr, one ``level: message``
line each (notes bare; time and logger at ``--log-level DEBUG``; journald's ``<N>``
priority prefix and no time under systemd, ``JOURNAL_STREAM`` set). ``record`` shows a
progress bar on stderr when it is a terminal (not with ``--quiet``); Ctrl-C stops it at
the next block of ticks with the log closed and complete, one line saying where, and exit
status 130. When stdout is closed early (``| head``) the files are already written and the
command ends quietly with status 141, as a tool killed by SIGPIPE would. These conventions
are ``clutch-gateway``'s too, from :mod:`clutch_gateway.dbc.cli`: the two tools must not
import each other.
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading
from collections.abc import Sequence
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING

from clutch_gateway.dbc import load_database
from clutch_gateway.dbc.cli import (
    EXIT_INTERRUPTED,
    CommandParser,
    add_command,
    interruptible,
    progress,
    run_main,
    tool_parser,
)

# The model (numba, scipy), python-can and numpy take a second or more to import: each
# command imports what it uses, and parsing the arguments imports none of them.
if TYPE_CHECKING:
    from clutch_gateway.plant.fault_injector import FaultCount, FaultInjector
    from clutch_gateway.plant.rig import Rig

#: Ticks a throwaway rig runs before the command's own: every compiled function of a tick is
#: then loaded (or compiled, with a note), none at the first deadline of ``run``.
WARM_UP_TICKS = 2
#: Progress of a recording: seconds of scenario done out of its duration.
_BAR = "{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s [{elapsed}<{remaining}]"

log = logging.getLogger(__name__)


def _add_model_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seed", type=int, default=0, help="seed of model error and sensor noise (default 0)")
    p.add_argument(
        "--params",
        action="append",
        default=[],
        metavar="FILE",
        help="parameter file replacing the shipped one of the model it names (repeatable)",
    )
    p.add_argument(
        "--mismatch",
        type=float,
        default=0.0,
        metavar="FRACTION",
        help="perturb every physical parameter by up to this fraction (default 0)",
    )
    p.add_argument("--noiseless", action="store_true", help="ideal sensors: no noise")


def _add_effect_arguments(g: argparse._ArgumentGroup, what: str, names: str) -> None:
    """``--ideal`` or ``--without`` for ``what`` and its effect ``names`` (``effects.resolve_effects``).

    The names are spelt out rather than imported: parsing the arguments imports no model.
    """
    which = g.add_mutually_exclusive_group()
    which.add_argument(
        "--ideal",
        action="store_true",
        default=None,
        help=f"the ideal {what}: no effects (as before them, bit for bit)",
    )
    which.add_argument(
        "--without",
        metavar="EFFECT[,EFFECT]",
        help=f"switch these effects off ({names}: docs/rig-realism.md); default: all on",
    )


def _add_rig_arguments(p: argparse.ArgumentParser) -> None:
    """The rig's effects and driving condition (docs/rig-realism.md), over CLUTCH_PLANT_* and the scenario."""
    g = p.add_argument_group(
        "rig effects and driving condition",
        "precedence: these options, then CLUTCH_PLANT_IDEAL, CLUTCH_PLANT_WITHOUT, CLUTCH_PLANT_CONDITION, "
        "CLUTCH_PLANT_VEHICLE_MASS, CLUTCH_PLANT_GRADE, CLUTCH_PLANT_ENGINE_TORQUE_SCALE, then the "
        "scenario's [condition] table",
    )
    _add_effect_arguments(
        g,
        "rig",
        "driver, hysteresis, overshoot, friction, leakage, temperature, air, line, friction-temperature, "
        "drift",
    )
    g.add_argument(
        "--condition",
        metavar="NAME",
        help="driving condition: nominal or off-nominal (1725 kg, 5 deg grade, engine torque +15 %%)",
    )
    g.add_argument("--vehicle-mass", type=float, metavar="KG", help="vehicle mass, kg")
    g.add_argument("--grade", type=float, metavar="DEG", help="road grade added to the scenario's, degrees")
    g.add_argument("--engine-torque-scale", type=float, metavar="F", help="factor on the engine map")


def _add_scenario_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", required=True, help="shipped scenario name or path of a .toml scenario")
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="seconds to simulate (default: the scenario's duration)",
    )


FAULT_HELP = """\
faults (--fault, repeatable; also a scenario's [[faults]] tables):
  KIND:TARGET[=VALUE]@WHEN    WHEN = START[+DURATION | xCOUNT][,rate=P] | rate=P
  frame faults, TARGET a message (RIG_Solenoid, RIG_PressuresA, RIG_PressuresB, RIG_Speeds):
    drop:RIG_PressuresA@2.0+0.05        drop the frames of [2.0, 2.05) s
    drop:RIG_PressuresA@rate=0.01       drop 1 % of the frames at random (seeded)
    delay:RIG_Speeds=5ms@4.0+0.1        send the frames 5 ms late
    crc:RIG_Solenoid@1.2x3              flip a payload bit of 3 frames, keep the CRC
    dlc:RIG_Speeds=6@3.0                truncate one frame to 6 bytes
    counter-freeze:RIG_PressuresB@2.0+0.02   counter stalls; frames re-sealed
    counter-jump:RIG_PressuresB=+3@2.5  counter skips 3; frame re-sealed
  sensor faults, TARGET a channel (ps4_a, current_b, engine_speed...) or MESSAGE.SIGNAL:
    stuck:ps4_a@1.5+0.5                 hold the last value (or stuck:ps4_a=0.2MPa@...)
    offset:ps4_a=0.05MPa@1.0            add 0.05 MPa from 1.0 s on
    drift:ps4_b=0.1MPa/s@1.0+2.0        add 0.1 MPa per s over [1, 3) s
    spike:ps4_a=0.3MPa@1.25             add 0.3 MPa to one sample
  command fault:
    dropout:current_a@1.0+0.1           the valve loses its current (physics and sensor)
  times in s (or 150ms); @T alone: one frame, or a sensor fault to the end of the run.
  units: MPa kPa bar Pa, A mA, rpm rad/s. Grammar in full: docs/faults.md."""


def _add_fault_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="SPEC",
        help="inject a fault (repeatable; grammar below); random ones follow --seed",
    )


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``clutch-plant``."""
    parser, common, sub = tool_parser(
        "clutch-plant", "Emulated electro-hydraulic clutch rig (two clutches, 2-speed AT powertrain) on CAN."
    )

    p_scenarios = add_command(
        sub, "scenarios", "list the shipped scenarios", "clutch-plant scenarios", common
    )
    p_scenarios.set_defaults(func=_cmd_scenarios)

    p_params = add_command(
        sub,
        "params",
        "list every model parameter with unit and source",
        "clutch-plant params --params my-hydraulics.toml",
        common,
    )
    p_params.add_argument("--params", action="append", default=[], metavar="FILE")
    p_params.set_defaults(func=_cmd_params)

    p_rec = add_command(
        sub,
        "record",
        "write a scenario's frames to a log, as fast as possible",
        "clutch-plant record --scenario shift-1-2 --duration 10 --out shift.blf --seed 1 --mismatch 0.05",
        common,
        FAULT_HELP,
    )
    _add_scenario_arguments(p_rec)
    p_rec.add_argument(
        "--out",
        required=True,
        type=Path,
        help="log file; format by suffix: .log (candump), .asc, .blf, .csv, .trc, .db",
    )
    p_rec.add_argument("--channel", default="vcan0", help="channel name written into the log (default vcan0)")
    p_rec.add_argument(
        "--start-time",
        type=float,
        default=0.0,
        metavar="S",
        help="timestamp of scenario time 0 in the log (default 0)",
    )
    _add_model_arguments(p_rec)
    _add_rig_arguments(p_rec)
    _add_fault_arguments(p_rec)
    p_rec.set_defaults(func=_cmd_record)

    p_run = add_command(
        sub,
        "run",
        "broadcast a scenario in real time on a python-can bus",
        "clutch-plant run --interface socketcan --channel vcan0 --scenario sine --duration 60",
        common,
        FAULT_HELP,
    )
    _add_scenario_arguments(p_run)
    # python-can's own bus options (-i/--interface, -c/--channel, -b/--bitrate, --fd,
    # --timing, --bus-kwargs ...); what is not given comes from python-can's configuration
    # ($CAN_INTERFACE, ~/.canrc ...), as for can.logger and can.viewer. Added when `run`
    # is parsed or its help shown: they import python-can.
    assert isinstance(p_run, CommandParser)
    p_run.defer(_add_bus_arguments)
    _add_model_arguments(p_run)
    _add_rig_arguments(p_run)
    _add_fault_arguments(p_run)
    p_run.add_argument(
        "--command",
        # Not "command": that is the subcommand's destination.
        dest="command_source",
        choices=("scenario", "bus"),
        default="scenario",
        help="where the solenoid currents come from: the scenario (default), or the bus: HIL mode, "
        "the TCU's TCU_SolenoidCommand, 0 A when it is missing, stale or fails E2E (docs/control.md)",
    )
    p_run.add_argument(
        "--pace",
        type=float,
        default=1.0,
        metavar="F",
        help="simulation pacing: F simulated s per wall s, 0 < F <= 1 (default 1, real time); every tick "
        "is run and sent, 1/F times further apart, for a machine that cannot keep the 1 ms tick; "
        "--duration and the summary's times are simulated",
    )
    p_run.set_defaults(func=_cmd_run)

    p_plot = add_command(
        sub,
        "plot-step",
        "plot the seed's Fig. 11 step response of one clutch",
        "clutch-plant plot-step --out step.png",
        common,
    )
    p_plot.add_argument(
        "--out", required=True, type=Path, help="image file; format by suffix (.png, .pdf, .svg...)"
    )
    p_plot.add_argument("--params", action="append", default=[], metavar="FILE")
    p_plot.set_defaults(func=_cmd_plot_step)

    _add_activity_command(sub, common)
    return parser


def _add_bus_arguments(p: argparse.ArgumentParser) -> None:
    import can.cli

    can.cli.add_bus_arguments(p)


def _rig(args: argparse.Namespace) -> tuple[Rig, float, FaultInjector]:
    import os

    from clutch_gateway.plant.effects import resolve_condition, resolve_effects
    from clutch_gateway.plant.errors import PlantError
    from clutch_gateway.plant.fault_grammar import check_within, parse_faults
    from clutch_gateway.plant.fault_injector import FaultInjector
    from clutch_gateway.plant.parameters import load_parameter_sets
    from clutch_gateway.plant.rig import Rig
    from clutch_gateway.plant.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    duration = scenario.duration if args.duration is None else args.duration
    if not duration > 0:
        raise PlantError(f"--duration must be positive, got {duration!r}")
    faults = scenario.faults + parse_faults(args.fault)
    check_within(faults, duration)
    params = load_parameter_sets(args.params)
    effects = resolve_effects(os.environ, ideal=bool(args.ideal), without=args.without)
    condition = resolve_condition(
        scenario.condition,
        os.environ,
        name=args.condition,
        vehicle_mass=args.vehicle_mass,
        grade_deg=args.grade,
        engine_torque_scale=args.engine_torque_scale,
    )
    injector = FaultInjector(faults, load_database(), seed=args.seed)
    rig = Rig(
        scenario,
        params,
        seed=args.seed,
        mismatch=args.mismatch,
        noiseless=args.noiseless,
        faults=injector,
        effects=effects,
        condition=condition,
    )
    return rig, duration, injector


def _prepared_rig(args: argparse.Namespace) -> tuple[Rig, float, FaultInjector]:
    """:func:`_rig`, its compiled code loaded before it runs: compiled first, with a note, on a first run."""
    from clutch_gateway.dbc.compiled import warm_up
    from clutch_gateway.plant.effects import describe_effects

    with warm_up(("plant",), "the rig's model", log):
        built = _rig(args)
        log.debug("%s; %s", describe_effects(built[0].effects), built[0].condition.describe())
        # A throwaway of its own: the command's rig starts at tick 0, its faults unspent.
        _rig(args)[0].run(WARM_UP_TICKS)
    return built


def _print_faults(counts: tuple[FaultCount, ...]) -> None:
    for c in counts:
        print(f"fault {c}")


def _cmd_scenarios(args: argparse.Namespace) -> int:
    from clutch_gateway.plant.scenario import list_scenarios

    for sc in list_scenarios():
        print(f"{sc.name:12s} {sc.duration:6.1f} s  {sc.description}")
    return 0


def _cmd_params(args: argparse.Namespace) -> int:
    from clutch_gateway.calib.parameters import SOURCE_MARKS
    from clutch_gateway.plant.parameters import load_parameter_sets

    for model, ps in load_parameter_sets(args.params).items():
        print(f"# {model} {ps.version}: {ps.title} ({ps.origin})")
        for par in ps.parameters.values():
            value = par.value if isinstance(par.value, float) else "table[" + str(len(par.value)) + "]"
            print(f"{par.name:28s} {value!s:>14} {par.unit:10s} [{par.source}] {par.note}")
    print("# sources: " + "; ".join(f"{k} = {v}" for k, v in SOURCE_MARKS.items()))
    return 0


def _cmd_record(args: argparse.Namespace) -> int:
    from clutch_gateway.plant.errors import OutputError
    from clutch_gateway.plant.frames import RigFramer
    from clutch_gateway.plant.recorder import record

    with interruptible() as stop:
        rig, duration, faults = _prepared_rig(args)
        if args.out.is_dir():
            raise OutputError(f"cannot write {args.out}: it is a directory")
        framer = RigFramer(load_database(), channel=args.channel)
        with progress(args.quiet, f"record {rig.scenario.name}", _BAR, duration) as update:
            summary = record(
                rig,
                framer,
                args.out,
                duration,
                start_time=args.start_time,
                faults=faults,
                stop=stop,
                progress=update,
            )
    if summary.interrupted:
        log.warning(
            "interrupted at scenario time %.3f s (log time %.6f s): partial output kept in %s "
            "(%d frames, closed and complete)",
            summary.duration,
            args.start_time + summary.duration,
            summary.path,
            summary.frames,
        )
    print(
        f"recorded {rig.scenario.name}: {summary.duration:.3f} s, {summary.frames} frames -> {summary.path} "
        f"in {summary.wall_time:.2f} s ({summary.speed_factor:.1f}x real time)"
        + (f", {summary.clamped} values clamped to their DBC range" if summary.clamped else "")
    )
    _print_faults(summary.faults)
    return EXIT_INTERRUPTED if summary.interrupted else 0


def _cmd_run(args: argparse.Namespace) -> int:
    import can
    import can.cli

    from clutch_gateway.dbc.ticker import REAL_TIME, check_pace, describe_pace
    from clutch_gateway.plant.command_input import CommandInput
    from clutch_gateway.plant.errors import PlantError
    from clutch_gateway.plant.frames import RigFramer
    from clutch_gateway.plant.realtime import broadcast

    try:
        pace = check_pace(args.pace)
    except ValueError as err:
        raise PlantError(f"--pace {err}") from err
    rig, duration, faults = _prepared_rig(args)
    stop = threading.Event()

    def _stop(signum: int, _frame: FrameType | None) -> None:
        stop.set()

    given = ":".join(str(getattr(args, k, "")) for k in ("interface", "channel") if k in args)
    # Put back on the way out: a caller in the same process (a test, an embedding tool)
    # keeps its own Ctrl-C.
    previous = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            bus = can.cli.create_bus_from_namespace(args)
        except argparse.ArgumentError as err:
            # python-can wraps whatever the interface raised; its message is the cause's.
            if "interface" not in args and isinstance(err.__cause__, can.CanInterfaceNotImplementedError):
                raise PlantError(
                    f"interface: not set (give --interface, or python-can's CAN_INTERFACE or interface in "
                    f"its ~/.canrc or /etc/can.conf): {err.__cause__}"
                ) from err
            raise PlantError(
                f"cannot open bus {given or '(python-can configuration)'}: {err.__cause__}"
            ) from err
        framer_db = load_database()
        framer = RigFramer(framer_db, channel=str(getattr(args, "channel", None) or bus.channel_info))
        try:
            paced = f"; {describe_pace(pace)}" if pace != 1.0 else ""
            print(f"broadcasting {rig.scenario.name} on {bus.channel_info} for {duration:g} s{paced}",
                  flush=True)
            command = CommandInput(framer_db) if args.command_source == "bus" else None
            if command is not None:
                # The rig reads the command and nothing else: the kernel drops the rest.
                bus.set_filters([{"can_id": command.frame_id, "can_mask": 0x7FF, "extended": False}])
            s = broadcast(rig, framer, bus, duration, stop=stop, faults=faults, command=command, pace=pace)
        finally:
            bus.shutdown()
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    p50, p99, worst = s.percentiles()
    w50, w99, wmax = s.wall_work()
    simulated = " (simulated time)" if pace != REAL_TIME else ""
    print(
        f"sent {s.frames_sent} frames in {s.ticks} ticks; skipped ticks {s.skipped_ticks}; "
        f"send errors {s.send_errors}; lateness p50 {p50 * 1e6:.0f} us, p99 {p99 * 1e6:.0f} us, "
        f"max {worst * 1e6:.0f} us; drift {s.drift * 1e6:+.0f} us{simulated}; work per tick "
        f"p50 {w50 * 1e6:.0f} us, p99 {w99 * 1e6:.0f} us, max {wmax * 1e6:.0f} us of wall time"
    )
    _print_faults(s.faults)
    if s.commands is not None:
        print(s.commands.line())
    return 0


def _cmd_plot_step(args: argparse.Namespace) -> int:
    from matplotlib.backend_bases import FigureCanvasBase

    from clutch_gateway.plant.errors import OutputError
    from clutch_gateway.plant.parameters import load_parameter_sets
    from clutch_gateway.plant.step_response import plot_step

    formats = FigureCanvasBase.get_supported_filetypes()
    if args.out.suffix and args.out.suffix[1:].lower() not in formats:
        raise OutputError(
            f"cannot write {args.out}: matplotlib writes no {args.out.suffix!r} images "
            f"(formats: {' '.join(sorted(formats))})"
        )
    if args.out.is_dir() or not args.out.parent.is_dir():
        raise OutputError(
            f"cannot write {args.out}: "
            + ("it is a directory" if args.out.is_dir() else f"no such directory {args.out.parent}")
        )
    params = load_parameter_sets(args.params)
    plot_step(args.out, params["hydraulics"])
    print(f"wrote {args.out}")
    return 0


def _add_activity_command(
    sub: argparse._SubParsersAction[argparse.ArgumentParser], common: argparse.ArgumentParser
) -> None:
    p = add_command(
        sub,
        "activity",
        "rank the full model's elements by their activity index over a scenario",
        "clutch-plant activity --scenario sine --clutch A --json sine-activity.json",
        common,
    )
    _add_scenario_arguments(p)
    p.add_argument(
        "--clutch", type=str.upper, choices=("A", "B"), default="A", help="whose actuator (default A)"
    )
    p.add_argument(
        "--threshold",
        type=float,
        default=1.0,
        metavar="PERCENT",
        help="index below which the method would drop an element (default 1 %%)",
    )
    p.add_argument("--json", type=Path, metavar="FILE", help="also write the report as JSON")
    p.add_argument("--params", action="append", default=[], metavar="FILE")
    p.add_argument("--seed", type=int, default=0, help="seed of the model error (default 0)")
    p.add_argument(
        "--mismatch",
        type=float,
        default=0.0,
        metavar="FRACTION",
        help="the rig's parameters perturbed by up to this fraction, as record's (default 0)",
    )
    # record's --ideal/--without (the same names, resolved by the same function over
    # CLUTCH_PLANT_IDEAL/CLUTCH_PLANT_WITHOUT), without its driving condition: the vehicle
    # does not reach one clutch's actuator at constant supply.
    g = p.add_argument_group(
        "actuator effects",
        "precedence: these options, then CLUTCH_PLANT_IDEAL, CLUTCH_PLANT_WITHOUT; the supply and the kiss "
        "point are held constant (the rig's line and drift effects never run here)",
    )
    _add_effect_arguments(g, "actuator", "driver, hysteresis, overshoot, friction, leakage, temperature, air")
    p.set_defaults(func=_cmd_activity)


def _cmd_activity(args: argparse.Namespace) -> int:
    import json
    import os

    from clutch_gateway.dbc.cli import check_output
    from clutch_gateway.dbc.compiled import compile_notice
    from clutch_gateway.plant import activity
    from clutch_gateway.plant.effects import resolve_effects
    from clutch_gateway.plant.errors import OutputError, PlantError
    from clutch_gateway.plant.parameters import load_parameter_sets
    from clutch_gateway.plant.rig import Rig
    from clutch_gateway.plant.scenario import load_scenario

    threshold = activity.check_threshold(args.threshold / 100.0)
    if args.json is not None:
        check_output("--json", args.json, OutputError)
    scenario = load_scenario(args.scenario)
    duration = scenario.duration if args.duration is None else args.duration
    if not duration > 0:
        raise PlantError(f"--duration must be positive, got {duration!r}")
    effects = resolve_effects(os.environ, ideal=bool(args.ideal), without=args.without)
    with compile_notice("the activity analysis", log):
        # The rig's own parameters of the clutch, perturbed as a recording's with the same seed
        # and its actuator's effects switched as the recording's.
        rig = Rig(
            scenario,
            load_parameter_sets(args.params),
            seed=args.seed,
            mismatch=args.mismatch,
            noiseless=True,
            effects=effects,
        )
        trajectory = activity.simulate(
            scenario, rig.hydraulics_a if args.clutch == "A" else rig.hydraulics_b, args.clutch, duration
        )
        report = activity.activity_report(
            trajectory, scenario=scenario.name, clutch=args.clutch, threshold=threshold
        )
    # The file first: a reader closing stdout early (| head) must not cost it.
    if args.json is not None:
        try:
            args.json.write_text(json.dumps(report.to_json(), indent=2) + "\n", encoding="utf-8")
        except OSError as err:
            raise OutputError(f"cannot write {args.json}: {err.strerror or err}") from err
    for line in activity.format_report(report):
        print(line)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``clutch-plant``; returns the exit status."""
    return run_main(argv, build_parser, errors=_errors, loggers=("clutch_gateway.plant",), log=log)


def _errors() -> tuple[type[Exception], ...]:
    """The errors a user can cause, imported only once a command has raised (they import numpy)."""
    from clutch_gateway.calib.parameters import ParameterError
    from clutch_gateway.plant.errors import PlantError

    return (PlantError, ParameterError)
