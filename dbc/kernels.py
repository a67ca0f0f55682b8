"""The gateway's compiled kernels: numba's just-in-time functions, or one module compiled ahead of time.

The UKF's tick, the reduced actuator model and the transmitter's seal are numba functions.
Loaded from numba's cache they still cost a gateway process about a second before its first
frame: importing numba (0.3 s on a 2-vCPU VM) and its first call of any function (0.65 s:
numba registers its implementations and imports ``scipy.linalg`` for its BLAS check), which
a replay of a short log or a service's start pays every time. So the modules that define
them decorate them with :func:`njit`, which defers numba's import to the first call (or
inspection) of one of them, and the gateway's commands call :func:`load_ahead_of_time`
before they build anything: it loads :data:`EXPORTS`, the functions Python calls, from an
extension module that numba's ahead-of-time compiler (``numba.pycc``) built from the same
Python functions, and :func:`compiled` hands each call site that build. numba is then
never imported. The machine code is the same as the just-in-time one's but for the target
CPU: the module is built for numba's portable ``generic`` x86-64, so that one build serves
the host and an emulated guest alike (the tests hold both to the same bytes out).

The module is built once per source: its name carries a hash of the source files of the
kernels (:data:`SOURCES`), the numba version and the Python version, and it is kept in
numba's cache directory (``$NUMBA_CACHE_DIR`` when set, else ``__pycache__`` next to this
module, else ``~/.cache/clutch_gateway``), so that a service user writes it where it writes
numba's cache. Building takes tens of seconds and a C compiler (``pycc`` compiles numba's
runtime helpers with it): the first run says so, and how long it took; when it cannot
build (no compiler, ``pycc`` gone from a later numba), it says why in one line and the
kernels are compiled just in time, as before. ``CLUTCH_KERNELS=jit`` chooses that too.

The kernels themselves stay ordinary numba functions for everything else: tests, the plant,
the ``filterpy`` backend call them, and numba compiles them at their first call.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.machinery
import importlib.metadata
import importlib.util
import logging
import os
import sys
import tempfile
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])

#: Environment variable choosing how the gateway's kernels are compiled: ``ahead`` (the
#: default, :func:`load_ahead_of_time`) or ``jit`` (numba at run time only).
KERNELS_ENV = "CLUTCH_KERNELS"
#: Prefix of the extension module's name; its hash follows.
MODULE_PREFIX = "clutch_kernels_"


@dataclass(frozen=True)
class Export:
    """One function of the ahead-of-time module: where it is defined, and its numba signature.

    The signature's types are those numba infers for the arguments the call site passes
    (``[::1]`` a C-contiguous array, ``[:]`` any), so that the build compiles the same
    specialisation the just-in-time dispatcher would.
    """

    module: str
    function: str
    signature: str

    @property
    def symbol(self) -> str:
        """Its name in the extension module."""
        return self.function.lstrip("_")


#: What the gateway calls from Python, in its processes' hot paths.
EXPORTS: tuple[Export, ...] = (
    Export(
        "clutch_gateway.gateway.estimators.ukf_kernel",
        "ukf_step",
        "Tuple((f8, f8, i8, b1, b1))(f8[::1], i8[::1], f8, f8, b1, f8)",
    ),
    Export(
        "clutch_gateway.gateway.estimators.actuator_model",
        "_propagate",
        "none(f8[:, ::1], f8[:], f8, f8, f8[:], f8, f8, f8, f8, f8, f8[:, ::1])",
    ),
    Export(
        "clutch_gateway.dbc.transmitter",
        "_seal_in_range",
        "Tuple((b1, u8))(f8[:, ::1], UniTuple(f8, 8), i8, i8, i8)",
    ),
)
#: Modules whose source the exported machine code depends on (the kernels' callees and the
#: constants they read, e.g. the CRC table), and this one (the signatures): the build's hash.
SOURCES: tuple[str, ...] = (
    "clutch_gateway.dbc.kernels",
    "clutch_gateway.dbc.e2e",
    "clutch_gateway.dbc.transmitter",
    "clutch_gateway.gateway.estimators.actuator_model",
    "clutch_gateway.gateway.estimators.ukf_kernel",
)

#: Kernels decorated so far, in definition order.
_DEFERRED: list[_Deferred] = []
#: numba's ``njit``, once numba has been imported for the kernels.
_NJIT: list[Callable[..., Any]] = []
#: Called with no argument when numba is first imported for the kernels (see
#: :func:`on_numba_import`).
_ON_IMPORT: list[Callable[[], object]] = []
#: (module, function) -> its ahead-of-time build, once loaded.
_AHEAD: dict[tuple[str, str], Callable[..., Any]] = {}


class _Deferred:
    """A kernel numba has not seen yet: numba's dispatcher is made at its first use.

    At that point every deferred kernel becomes a dispatcher, in its own module and in
    every module of the package that imported it by name, since numba compiles a kernel's
    callees from its module's globals, and those must be dispatchers then.
    """

    __slots__ = ("dispatcher", "options", "py_func")

    def __init__(self, py_func: Callable[..., Any], options: dict[str, Any]) -> None:
        self.py_func = py_func
        self.options = options
        self.dispatcher: Any = None

    def __call__(self, *args: Any) -> Any:
        _jit_all()
        return self.dispatcher(*args)

    def __getattr__(self, name: str) -> Any:
        # signatures, overloads, inspect_types ...: the dispatcher's.
        _jit_all()
        return getattr(self.dispatcher, name)


def njit(**options: Any) -> Callable[[F], F]:
    """numba's ``njit(**options)``, with numba imported only when a kernel is first used.

    Once numba is imported (by a kernel's first call, or by a module of the plant) the
    decorator is numba's own.
    """

    def decorate(func: F) -> F:
        if _NJIT:
            return _NJIT[0](**options)(func)  # type: ignore[no-any-return]
        deferred = _Deferred(func, options)
        _DEFERRED.append(deferred)
        return deferred  # type: ignore[return-value]

    return decorate


def on_numba_import(hook: Callable[[], object]) -> None:
    """Call ``hook()`` when numba is imported for the kernels (now, if it already is)."""
    if _NJIT:
        hook()
    else:
        _ON_IMPORT.append(hook)


def _jit_all() -> None:
    if _NJIT:
        return
    from numba import njit as numba_njit

    _NJIT.append(numba_njit)
    for deferred in _DEFERRED:
        deferred.dispatcher = numba_njit(**deferred.options)(deferred.py_func)
    replaced = {id(d): d.dispatcher for d in _DEFERRED}
    for name, module in list(sys.modules.items()):
        if name.startswith("clutch_gateway."):
            space = vars(module)
            for key, value in list(space.items()):
                if type(value) is _Deferred:
                    space[key] = replaced[id(value)]
    for hook in _ON_IMPORT:
        hook()
    _ON_IMPORT.clear()


def compiled(kernel: F) -> F:
    """What a call site should call for ``kernel``: its ahead-of-time build when loaded, else numba's.

    A call site in a hot path takes it once, when it is built (a transmitter, an
    estimator), so that its calls go straight to the machine code; a plain function asks
    on each call (a dictionary lookup).
    """
    if _AHEAD:
        func = getattr(kernel, "py_func", kernel)
        found = _AHEAD.get((func.__module__, func.__name__))
        if found is not None:
            return found  # type: ignore[return-value]
    if isinstance(kernel, _Deferred):
        _jit_all()
        return kernel.dispatcher  # type: ignore[no-any-return]
    return kernel


def is_ahead_of_time(func: Callable[..., Any]) -> bool:
    """Whether ``func``, what :func:`compiled` gave, is a function of the ahead-of-time module.

    Its arguments are then converted as its signature says (a tuple of float64 takes an
    ``int`` as ``float()`` does), where numba's dispatcher types them as they come.
    """
    return any(func is found for found in _AHEAD.values())


def module_name() -> str:
    """The ahead-of-time module's name for these sources, this numba and this Python."""
    digest = hashlib.sha256()
    for name in SOURCES:
        spec = importlib.util.find_spec(name)
        if spec is None or spec.origin is None:
            raise ImportError(f"no source for {name}")
        digest.update(name.encode())
        digest.update(Path(spec.origin).read_bytes())
    digest.update(importlib.metadata.version("numba").encode())
    digest.update(sys.version.encode())
    return MODULE_PREFIX + digest.hexdigest()[:16]


def cache_directory() -> Path:
    """Where the module is kept: numba's cache directory's rule, for this package."""
    env = os.environ.get("NUMBA_CACHE_DIR")
    if env:
        return Path(env) / "clutch_gateway"
    here = Path(__file__).resolve().parent / "__pycache__"
    try:
        here.mkdir(exist_ok=True)
        if os.access(here, os.W_OK):
            return here
    except OSError:
        pass
    return Path.home() / ".cache" / "clutch_gateway"


def module_path() -> Path:
    """The module's file in :func:`cache_directory`."""
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    return cache_directory() / f"{module_name()}{suffix}"


def build_ahead_of_time(path: Path) -> None:
    """Compile :data:`EXPORTS` ahead of time into the extension module ``path``.

    Built in a directory of its own beside ``path`` and moved there whole, so that a
    process loading it never sees half a file, and two building at once both succeed.

    Raises
    ------
    Exception
        Whatever numba's ``pycc`` or the C compiler raise (the caller reports it).
    """
    _jit_all()
    with warnings.catch_warnings():
        # pycc has been "pending deprecation" since numba 0.57, without a replacement yet.
        warnings.simplefilter("ignore")
        from numba.pycc import CC  # type: ignore[attr-defined]

        name = path.name.split(".")[0]
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(prefix=f".{name}-", dir=path.parent) as work:
            cc = CC(name, source_module=__name__)  # type: ignore[no-untyped-call]
            cc.output_dir = work
            cc.output_file = path.name
            # The portable target: a guest's emulated CPU runs what the host built.
            cc.target_cpu = "generic"
            for export in EXPORTS:
                kernel = getattr(importlib.import_module(export.module), export.function)
                cc.export(export.symbol, export.signature)(kernel.py_func)  # type: ignore[no-untyped-call]
            cc.compile()
            os.replace(Path(work) / path.name, path)


def _load(path: Path) -> None:
    name = path.name.split(".")[0]
    loader = importlib.machinery.ExtensionFileLoader(name, str(path))
    spec = importlib.util.spec_from_file_location(name, path, loader=loader)
    if spec is None:
        raise ImportError(f"cannot load {path}")
    module = importlib.util.module_from_spec(spec)
    loader.exec_module(module)
    for export in EXPORTS:
        _AHEAD[(export.module, export.function)] = getattr(module, export.symbol)


def ensure_ahead_of_time(log: logging.Logger, clock: Callable[[], float] = time.perf_counter) -> Path | None:
    """The module's path, built first if it is not there yet (the first run), with two notes.

    Parameters
    ----------
    log : logging.Logger
        Where the first run's two notes go (INFO), and why a build failed (WARNING).
    clock : callable
        Seconds, for the build's time.

    Returns
    -------
    Path or None
        None when it could not be built (the warning says why).
    """
    try:
        path = module_path()
        if not path.exists():
            log.info("compiling the gateway's kernels ahead of time for this machine "
                     "(first run; cached in %s) ...", path.parent)
            started = clock()
            build_ahead_of_time(path)
            log.info("... compiled the gateway's kernels in %.1f s", clock() - started)
    except Exception as err:
        # Whatever a compiler or numba's pycc raises: the just-in-time kernels still work.
        _cannot(log, err)
        return None
    return path


def _cannot(log: logging.Logger, err: Exception) -> None:
    reason = " ".join(f"{type(err).__name__}: {err}".split())
    log.warning("cannot compile the gateway's kernels ahead of time (%s); numba compiles them at run time",
                reason[:300])


def load_ahead_of_time(log: logging.Logger, clock: Callable[[], float] = time.perf_counter) -> bool:
    """Load the kernels compiled ahead of time, building them first if this is the first run.

    Call it before the estimators and transmitters are built: they take their kernels
    from :func:`compiled` then.

    Parameters
    ----------
    log, clock
        As :func:`ensure_ahead_of_time`'s.

    Returns
    -------
    bool
        Whether the module is loaded; False with ``CLUTCH_KERNELS=jit``, or when it could
        not be built or loaded (then numba compiles the kernels at run time).
    """
    if _AHEAD:
        return True
    choice = os.environ.get(KERNELS_ENV, "ahead")
    if choice == "jit":
        return False
    if choice != "ahead":
        log.warning("%s=%s: expected 'ahead' or 'jit'; using 'ahead'", KERNELS_ENV, choice)
    path = ensure_ahead_of_time(log, clock)
    if path is None:
        return False
    try:
        _load(path)
    except Exception as err:
        _cannot(log, err)
        _AHEAD.clear()
        return False
    return True
