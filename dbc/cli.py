"""The conventions both command lines (``clutch-plant``, ``clutch-gateway``) share.

Diagnostics go through :mod:`logging` to stderr, one ``level: message`` line each
(notes bare), with the time and logger at ``--log-level DEBUG``; under systemd
(``JOURNAL_STREAM`` set) each line starts with journald's ``<N>`` priority instead.
Every command takes ``--debug``, ``-q/--quiet`` and ``--log-level`` before or after its
name; its help shows a one-line description and an example. Ctrl-C can be turned into an
event the work polls (:func:`interruptible`), a long run shows a progress bar on a
terminal (:func:`progress`), and :func:`run_main` gives both tools the same exit
statuses: 1 with one ``error: ...`` line for the tool's own errors, 130 for SIGINT, 141
when stdout was closed early (``| head``).

It lives in ``dbc`` because this is the one package both tools already import and the two
must not import each other; what differs (logger names, error classes, program names)
is passed in.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from types import FrameType
from typing import Any

#: Exit status of a command stopped by SIGINT, and of one whose stdout was closed (128 + SIGPIPE).
EXIT_INTERRUPTED = 130
EXIT_BROKEN_PIPE = 141
#: The values of ``--log-level``.
LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")
# Named alike by both tools (one process may run both, as the tests do): a second
# set-up replaces the first one's handler, whose stream may be gone.
_LOG_HANDLER = "clutch-cli"


class LineFormatter(logging.Formatter):
    """One line per record: ``level: message``, notes (INFO) bare, as command-line tools print.

    Under systemd the line starts with journald's ``<N>`` priority instead of a time
    (sd-daemon(3)); elsewhere the time and logger are added when ``stamped``.

    Parameters
    ----------
    journald : bool
        Prefix journald's priority (7 debug, 6 info, 4 warning, 3 error, 2 critical), no time.
    stamped : bool
        Prefix the time and the logger's name (ignored under ``journald``, which adds the time).
    """

    def __init__(self, *, journald: bool, stamped: bool) -> None:
        super().__init__()
        self._journald = journald
        self._stamped = stamped

    def format(self, record: logging.LogRecord) -> str:
        text = record.getMessage()
        if record.levelno != logging.INFO:
            text = f"{record.levelname.lower()}: {text}"
        if self._journald:
            levels = (logging.INFO, logging.WARNING, logging.ERROR, logging.CRITICAL)
            return f"<{(7, 6, 4, 3, 2)[sum(record.levelno >= lv for lv in levels)]}>{text}"
        return f"{self.formatTime(record)} {record.name} {text}" if self._stamped else text


def setup_logging(level_name: str, quiet: bool, loggers: Sequence[str]) -> None:
    """Send diagnostics to stderr, one :class:`LineFormatter` line each.

    Parameters
    ----------
    level_name : str
        One of :data:`LOG_LEVELS`: the least severe record shown.
    quiet : bool
        Show nothing below WARNING whatever ``level_name`` says.
    loggers : Sequence[str]
        The tool's own loggers (e.g. ``clutch_gateway.plant``), which get the level. Other
        libraries' (python-can, numba) go through the root logger, which passes only
        WARNING and above unless DEBUG is asked for: their notes are not the tool's.
    """
    level = logging.getLevelNamesMapping()[level_name]
    if quiet:
        level = max(level, logging.WARNING)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(
        LineFormatter(journald="JOURNAL_STREAM" in os.environ, stamped=level <= logging.DEBUG)
    )
    handler.setLevel(level)
    handler.set_name(_LOG_HANDLER)
    root = logging.getLogger()
    for old in [h for h in root.handlers if h.get_name() == _LOG_HANDLER]:
        root.removeHandler(old)
    root.addHandler(handler)
    root.setLevel(logging.DEBUG if level <= logging.DEBUG else logging.WARNING)
    for ours in loggers:
        logging.getLogger(ours).setLevel(level)


def package_version(distribution: str = "clutch-gateway") -> str:
    """The installed version of ``distribution``, or ``(not installed)``."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(distribution)
    except PackageNotFoundError:
        return "(not installed)"


def add_global_arguments(p: argparse.ArgumentParser, *, suppress: bool) -> None:
    """The options every command takes, before or after its name.

    After it they come from the subcommand's parser, whose defaults must not overwrite a
    value given before the name: there they default to ``argparse.SUPPRESS``.
    """

    def default(value: object) -> Any:
        return argparse.SUPPRESS if suppress else value

    p.add_argument("--debug", action="store_true", default=default(False), help="show tracebacks")
    p.add_argument(
        "-q",
        "--quiet",
        action="store_true",
        default=default(False),
        help="no progress bar and no notes: only results, warnings and errors",
    )
    p.add_argument(
        "--log-level",
        type=str.upper,
        choices=LOG_LEVELS,
        default=default("INFO"),
        help="least severe diagnostics shown on stderr (default INFO)",
    )


class _VersionAction(argparse.Action):
    """``--version``: the installed version, looked up only when asked for.

    :mod:`importlib.metadata` costs a tenth of a second to import, which every command
    would otherwise pay for an option it is rarely given.
    """

    def __init__(
        self, option_strings: Sequence[str], distribution: str, dest: str = argparse.SUPPRESS
    ) -> None:
        super().__init__(
            option_strings,
            dest,
            nargs=0,
            default=argparse.SUPPRESS,
            help="show program's version number and exit",
        )
        self.distribution = distribution

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: Any,
        option: str | None = None,
    ) -> None:
        parser._print_message(f"{parser.prog} {package_version(self.distribution)}\n", sys.stdout)
        parser.exit()


class CommandParser(argparse.ArgumentParser):
    """A command's parser whose costly arguments are added only when the command is used.

    :meth:`defer` registers a function adding arguments (python-can's bus options import
    python-can, a third of a second); it runs when this command's arguments are parsed or
    its help or usage is shown, never for another command or the tool's ``--help``. The
    arguments it adds take the place they would have had if added at :meth:`defer`, so
    help and usage read as if they had been there all along.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._deferred: list[tuple[int, int, Callable[[argparse.ArgumentParser], None]]] = []

    def defer(self, add: Callable[[argparse.ArgumentParser], None]) -> None:
        """Have ``add(self)`` add its arguments when they are first needed."""
        self._deferred.append((len(self._actions), len(self._action_groups), add))

    def _realise(self) -> None:
        # Later positions first, so that the earlier indices still hold.
        deferred, self._deferred = self._deferred, []
        for at, groups_at, add in reversed(deferred):
            n, g = len(self._actions), len(self._action_groups)
            add(self)
            actions, groups = self._actions[n:], self._action_groups[g:]
            del self._actions[n:], self._action_groups[g:]
            self._actions[at:at] = actions
            self._action_groups[groups_at:groups_at] = groups

    def parse_known_args(self, args: Any = None, namespace: Any = None) -> Any:
        self._realise()
        return super().parse_known_args(args, namespace)

    def format_help(self) -> str:
        self._realise()
        return super().format_help()

    def format_usage(self) -> str:
        self._realise()
        return super().format_usage()


def tool_parser(
    prog: str, description: str, distribution: str = "clutch-gateway"
) -> tuple[
    argparse.ArgumentParser, argparse.ArgumentParser, argparse._SubParsersAction[argparse.ArgumentParser]
]:
    """A tool's top-level parser with ``--version`` and the global options.

    Parameters
    ----------
    prog, description : str
        The program's name and its one-line description.
    distribution : str
        The distribution whose version ``--version`` shows.

    Returns
    -------
    parser : argparse.ArgumentParser
        The top-level parser.
    common : argparse.ArgumentParser
        The parent giving every command the global options after its name (:func:`add_command`).
    sub : argparse._SubParsersAction
        Where the commands go; one is required.
    """
    parser = argparse.ArgumentParser(prog=prog, description=description)
    parser.add_argument("--version", action=_VersionAction, distribution=distribution)
    add_global_arguments(parser, suppress=False)
    common = argparse.ArgumentParser(add_help=False)
    add_global_arguments(common, suppress=True)
    return parser, common, parser.add_subparsers(dest="command", required=True, parser_class=CommandParser)


def add_command(
    sub: Any,
    name: str,
    summary: str,
    example: str,
    common: argparse.ArgumentParser,
    more: str = "",
    formatter_class: type[argparse.HelpFormatter] = argparse.RawDescriptionHelpFormatter,
) -> argparse.ArgumentParser:
    """A subcommand with its one-line description and an example (then ``more``) in its help.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The top-level parser's subparsers.
    name, summary, example : str
        The command's name, its description in lower case without a full stop, and one
        command line using it.
    common : argparse.ArgumentParser
        Parent holding the global options (:func:`add_global_arguments` with ``suppress``).
    more : str
        Text after the example, kept as written (a grammar, a table).
    formatter_class : type[argparse.HelpFormatter]
        Help formatter; it must keep the epilog as written.
    """
    parser: argparse.ArgumentParser = sub.add_parser(
        name,
        help=summary,
        description=summary[0].upper() + summary[1:] + ".",
        epilog="example:\n  " + example + ("\n\n" + more if more else ""),
        formatter_class=formatter_class,
        parents=[common],
    )
    return parser


@contextmanager
def interruptible() -> Iterator[threading.Event]:
    """SIGINT sets the event instead of raising KeyboardInterrupt wherever the work is.

    The work polls the event at points where stopping leaves its output complete (the
    next frame, the next block of ticks); the previous handler is restored on exit.
    """
    stop = threading.Event()

    def _stop(signum: int, _frame: FrameType | None) -> None:
        stop.set()

    previous = signal.signal(signal.SIGINT, _stop)
    try:
        yield stop
    finally:
        signal.signal(signal.SIGINT, previous)


@contextmanager
def progress(
    quiet: bool, desc: str, bar_format: str, total: float | None = None
) -> Iterator[Callable[[float], None] | None]:
    """A progress bar on stderr when it is a terminal; None otherwise or when ``quiet``.

    Parameters
    ----------
    quiet : bool
        ``--quiet`` was given: no bar.
    desc : str
        The bar's label.
    bar_format : str
        tqdm's ``bar_format``.
    total : float, optional
        The amount at the end, s; None for an open-ended count.

    Yields
    ------
    callable or None
        ``update(t)`` setting the bar to ``t`` seconds done, or None without a bar.
    """
    if quiet or not sys.stderr.isatty():
        yield None
        return
    from tqdm import tqdm

    with tqdm(total=total, desc=desc, unit="s", file=sys.stderr, leave=False, bar_format=bar_format) as bar:

        def update(t: float) -> None:
            bar.update(t - bar.n)

        yield update


def check_output(option: str, path: Path, error: type[Exception]) -> None:
    """Refuse an output file that could not be written, before the work that produces it.

    Raises
    ------
    error
        ``path`` is a directory, or its directory does not exist.
    """
    if path.is_dir():
        raise error(f"{option} {path}: is a directory")
    if not path.parent.is_dir():
        raise error(f"{option} {path}: no such directory {path.parent}")


def run_main(
    argv: Sequence[str] | None,
    build_parser: Callable[[], argparse.ArgumentParser],
    *,
    errors: tuple[type[Exception], ...] | Callable[[], tuple[type[Exception], ...]],
    loggers: Sequence[str],
    log: logging.Logger,
) -> int:
    """Parse ``argv``, run the chosen command (``args.func(args)``) and return the exit status.

    Parameters
    ----------
    argv : Sequence[str] or None
        The arguments, None for ``sys.argv[1:]``.
    build_parser : callable
        Returns the tool's parser (:func:`tool_parser`), whose commands set ``func``.
    errors : tuple of exception classes, or a callable returning one
        Errors a user can cause: one ``error: ...`` line and status 1 (the traceback with ``--debug``).
        A callable is called only when a command raised, so that the modules defining
        them (and what those import) load only for the commands that need them.
    loggers : Sequence[str]
        The tool's loggers, for :func:`setup_logging`.
    log : logging.Logger
        Where the error and interruption lines go.
    """
    try:
        args = build_parser().parse_args(argv)
        setup_logging(args.log_level, args.quiet, loggers)
        status = _dispatch(args, errors, log)
        sys.stdout.flush()
    except BrokenPipeError:
        # The reader closed stdout (| head): the files are written, the rest of the output
        # has nowhere to go. Python's documented handling (signal module, "Note on
        # SIGPIPE"): point stdout at devnull so the flush at exit cannot fail again.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return EXIT_BROKEN_PIPE
    return status


def _dispatch(
    args: argparse.Namespace,
    errors: tuple[type[Exception], ...] | Callable[[], tuple[type[Exception], ...]],
    log: logging.Logger,
) -> int:
    try:
        status: int = args.func(args)
        return status
    except Exception as err:
        if args.debug or not isinstance(err, errors if isinstance(errors, tuple) else errors()):
            raise
        log.error("%s", err)
        return 1
    except KeyboardInterrupt:
        # Commands that write files catch SIGINT themselves and say what they kept;
        # elsewhere nothing is half-written.
        if args.debug:
            raise
        log.warning("interrupted")
        return EXIT_INTERRUPTED
