"""The command-line conventions both tools share: log lines, set-up, exit statuses."""

from __future__ import annotations

import argparse
import io
import logging
import subprocess
import sys
from collections.abc import Callable, Iterator

import pytest

from clutch_gateway.dbc.cli import (
    EXIT_INTERRUPTED,
    CommandParser,
    LineFormatter,
    add_command,
    add_global_arguments,
    run_main,
    setup_logging,
    tool_parser,
)

#: What a command line must not import merely to parse its arguments or show its help.
HEAVY = ("numpy", "scipy", "numba", "filterpy", "cantools", "can", "matplotlib", "tqdm", "importlib.metadata")


def _record(level: int, message: str = "valve %s", name: str = "clutch_gateway.plant.x") -> logging.LogRecord:
    return logging.LogRecord(name, level, __file__, 1, message, ("A",), None)


@pytest.fixture
def clean_root() -> Iterator[None]:
    """Restore the root logger's handlers and level, and our loggers' levels, after a set-up."""
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    ours = {n: logging.getLogger(n).level for n in ("clutch_gateway.plant", "clutch_gateway.gateway")}
    yield
    root.handlers[:] = handlers
    root.setLevel(level)
    for name, lv in ours.items():
        logging.getLogger(name).setLevel(lv)


@pytest.mark.parametrize(
    ("level", "priority"),
    [
        (logging.DEBUG, 7),
        (logging.INFO, 6),
        (logging.WARNING, 4),
        (logging.ERROR, 3),
        (logging.CRITICAL, 2),
    ],
)
def test_journald_lines_carry_the_syslog_priority(level: int, priority: int) -> None:
    # journald adds the time itself: none in the line even when stamped is asked for.
    text = "valve A" if level == logging.INFO else f"{logging.getLevelName(level).lower()}: valve A"
    assert LineFormatter(journald=True, stamped=True).format(_record(level)) == f"<{priority}>{text}"


def test_plain_lines_are_level_colon_message_and_notes_bare() -> None:
    fmt = LineFormatter(journald=False, stamped=False)
    assert fmt.format(_record(logging.INFO)) == "valve A"
    assert fmt.format(_record(logging.WARNING)) == "warning: valve A"
    assert fmt.format(_record(logging.ERROR)) == "error: valve A"


def test_stamped_lines_name_the_logger_after_the_time() -> None:
    line = LineFormatter(journald=False, stamped=True).format(_record(logging.WARNING))
    time_part, rest = line.split(" clutch_gateway.plant.x ", 1)
    assert rest == "warning: valve A"
    assert time_part[:2] == "20" and len(time_part) >= len("2026-01-01 00:00:00")


def test_a_second_setup_replaces_the_first_handler(
    clean_root: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    first, second = io.StringIO(), io.StringIO()
    monkeypatch.delenv("JOURNAL_STREAM", raising=False)
    monkeypatch.setattr("sys.stderr", first)
    setup_logging("INFO", False, ("clutch_gateway.gateway",))
    monkeypatch.setattr("sys.stderr", second)
    setup_logging("INFO", False, ("clutch_gateway.plant",))
    logging.getLogger("clutch_gateway.plant.rig").warning("pressure %d", 3)
    assert first.getvalue() == ""
    assert second.getvalue() == "warning: pressure 3\n"


def test_quiet_shows_nothing_below_warning_whatever_the_level(
    clean_root: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    err = io.StringIO()
    monkeypatch.delenv("JOURNAL_STREAM", raising=False)
    monkeypatch.setattr("sys.stderr", err)
    setup_logging("INFO", False, ("clutch_gateway.plant",))
    logging.getLogger("clutch_gateway.plant").info("ours")
    setup_logging("DEBUG", True, ("clutch_gateway.plant",))
    logging.getLogger("clutch_gateway.plant").info("quiet note")
    logging.getLogger("clutch_gateway.plant").warning("quiet warning")
    assert err.getvalue() == "ours\nwarning: quiet warning\n"


@pytest.mark.parametrize(("level", "shown"), [("INFO", "ours\nwarning: can's\n"), ("DEBUG", None)])
def test_other_libraries_notes_show_only_at_debug(
    clean_root: None, monkeypatch: pytest.MonkeyPatch, level: str, shown: str | None
) -> None:
    # python-can's and numba's INFO records are theirs, not the tool's: below WARNING
    # they are shown only when DEBUG is asked for.
    err = io.StringIO()
    monkeypatch.delenv("JOURNAL_STREAM", raising=False)
    monkeypatch.setattr("sys.stderr", err)
    setup_logging(level, False, ("clutch_gateway.plant",))
    logging.getLogger("clutch_gateway.plant").info("ours")
    logging.getLogger("can.interfaces.x").info("can's note")
    logging.getLogger("can.interfaces.x").warning("can's")
    if shown is not None:
        assert err.getvalue() == shown
    else:
        lines = err.getvalue().splitlines()
        assert any(line.endswith("can.interfaces.x can's note") for line in lines), lines


class _ToolError(Exception):
    pass


def _parser(func: object) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tool")
    add_global_arguments(parser, suppress=False)
    common = argparse.ArgumentParser(add_help=False)
    add_global_arguments(common, suppress=True)
    sub = parser.add_subparsers(dest="command", required=True)
    add_command(sub, "go", "do it", "tool go", common).set_defaults(func=func)
    return parser


def _fails(args: argparse.Namespace) -> int:
    raise _ToolError("no such file x.log")


def _interrupted(args: argparse.Namespace) -> int:
    raise KeyboardInterrupt


def test_run_main_turns_the_tools_errors_into_one_line_and_status_1(
    clean_root: None, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.delenv("JOURNAL_STREAM", raising=False)
    log = logging.getLogger("clutch_gateway.plant.cli")
    status = run_main(
        ["go"], lambda: _parser(_fails), errors=(_ToolError,), loggers=("clutch_gateway.plant",), log=log
    )
    assert status == 1
    assert capsys.readouterr().err == "error: no such file x.log\n"
    # --debug after the command's name still reaches the top level: the traceback instead.
    with pytest.raises(_ToolError):
        run_main(["go", "--debug"], lambda: _parser(_fails), errors=(_ToolError,), loggers=(), log=log)


def test_run_main_lets_other_errors_through_and_reports_ctrl_c(
    clean_root: None, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.delenv("JOURNAL_STREAM", raising=False)
    log = logging.getLogger("clutch_gateway.plant.cli")
    with pytest.raises(_ToolError):
        run_main(["go"], lambda: _parser(_fails), errors=(ValueError,), loggers=(), log=log)
    capsys.readouterr()
    status = run_main(
        ["go"], lambda: _parser(_interrupted), errors=(), loggers=("clutch_gateway.plant",), log=log
    )
    assert status == EXIT_INTERRUPTED
    assert capsys.readouterr().err == "warning: interrupted\n"


def _bus_like(p: argparse.ArgumentParser) -> None:
    group = p.add_argument_group("bus arguments")
    group.add_argument("-c", "--channel", help="the channel")
    group.add_argument("--fd", action="store_true", help="CAN FD")


def _tool(run_arguments: Callable[[argparse.ArgumentParser], None]) -> argparse.ArgumentParser:
    parser, common, sub = tool_parser("tool", "A tool.")
    add_command(sub, "other", "do something else", "tool other", common).set_defaults(func=_fails)
    p_run = add_command(sub, "run", "run it", "tool run -c x", common)
    p_run.add_argument("--before", help="given before the bus options")
    run_arguments(p_run)
    p_run.add_argument("--after", help="given after them")
    p_run.add_argument_group("more").add_argument("--late", help="in a later group")
    return parser


def _subparser(parser: argparse.ArgumentParser, name: str) -> argparse.ArgumentParser:
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    found: argparse.ArgumentParser = sub.choices[name]
    return found


def test_deferred_arguments_read_in_help_and_usage_as_if_added_in_place() -> None:
    calls: list[str] = []

    def deferred(p: argparse.ArgumentParser) -> None:
        assert isinstance(p, CommandParser)
        calls.append("added")
        _bus_like(p)

    eager = _subparser(_tool(_bus_like), "run")
    lazy_tool = _tool(lambda p: p.defer(deferred))  # type: ignore[attr-defined]
    lazy_tool.format_help()
    lazy_tool.parse_args(["other"])
    assert calls == []
    lazy = _subparser(lazy_tool, "run")
    assert lazy.format_usage() == eager.format_usage()
    assert lazy.format_help() == eager.format_help()
    assert calls == ["added"]


def test_deferred_arguments_are_parsed_once_the_command_is_chosen() -> None:
    tool = _tool(lambda p: p.defer(_bus_like))  # type: ignore[attr-defined]
    args = tool.parse_args(["run", "--before", "b", "-c", "vcan0", "--fd", "--after", "a"])
    assert (args.before, args.channel, args.fd, args.after) == ("b", "vcan0", True, "a")


def test_run_main_imports_the_tools_errors_only_when_a_command_raised(
    clean_root: None, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.delenv("JOURNAL_STREAM", raising=False)
    asked: list[bool] = []

    def errors() -> tuple[type[Exception], ...]:
        asked.append(True)
        return (_ToolError,)

    log = logging.getLogger("clutch_gateway.plant.cli")
    assert run_main(["go"], lambda: _parser(lambda a: 0), errors=errors, loggers=(), log=log) == 0
    assert asked == []
    assert run_main(["go"], lambda: _parser(_fails), errors=errors, loggers=(), log=log) == 1
    assert asked == [True]
    assert capsys.readouterr().err == "error: no such file x.log\n"


#: A command line, and what it needs for itself: run's bus options are python-can's (which reads
#: its entry points), --version is metadata, the gateway's --estimator help lists the registry
#: (entry points; its seam types are numpy's).
HELP_CASES = [
    ("plant", ["--help"], ()),
    ("gateway", ["--help"], ()),
    ("plant", ["--version"], ("importlib.metadata",)),
    ("gateway", ["--version"], ("importlib.metadata",)),
    ("plant", ["record", "--help"], ()),
    ("plant", ["run", "--help"], ("can", "importlib.metadata")),
    ("gateway", ["replay", "--help"], ("numpy", "importlib.metadata")),
    ("gateway", ["run", "--help"], ("can", "numpy", "importlib.metadata")),
]


@pytest.mark.parametrize(("tool", "argv", "needed"), HELP_CASES)
def test_help_and_version_import_none_of_the_heavy_libraries(
    tool: str, argv: list[str], needed: tuple[str, ...]
) -> None:
    heavy = tuple(m for m in HEAVY if m not in needed)
    code = (
        "import sys\n"
        f"from clutch_gateway.{tool}.cli import main\n"
        "try:\n"
        f"    main({argv!r})\n"
        "except SystemExit as e:\n"
        "    assert e.code == 0, e.code\n"
        f"loaded = sorted(m for m in sys.modules if m in {heavy!r} or m.split('.')[0] in {heavy!r})\n"
        "print('loaded:', loaded, file=sys.stderr)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120
    )
    assert out.stdout.startswith(("usage:", f"clutch-{tool} "))
    assert out.stderr.strip().splitlines()[-1] == "loaded: []", out.stderr
