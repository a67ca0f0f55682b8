"""Fuzzing of the decode and log-reading paths: arbitrary frames, and damaged logs of every format.

Targets (hypothesis drives all of them):

* ``frames``, ``check-frames``: the frame-check properties of ``test_properties_decode``
  (input monitor against a reference, ``check``'s counts), on fresh examples;
* ``<format>``: a valid log in each format python-can writes (candump ``.log``, ``.asc``,
  ``.csv``, ``.trc``, ``.blf`` compressed and not, ``.db``, ``.log.gz``) mutated byte-wise
  (bytes set, cut, inserted from a dictionary of the formats' tokens, lines duplicated,
  digits changed, the file truncated), and ``candump-grammar``: candump files of lines
  that pass the line check, built from its own regular expression.

Each log goes through ``replay`` (strict and ``skip_bad``) and ``check``. What may come
out is a result, or a :class:`~clutch_gateway.gateway.errors.LogError` that names the file and its line
or frame, or says what is wrong with the whole file (it cannot be opened at all, holds no
CAN frames, carries the rig's frames on several channels); with ``skip_bad`` only the
latter, every other bad record counted; ``check`` fails only where the strict replay
does. Any other exception, or a hang (one log taking more than a minute), is a finding.

Under ``make test`` each target runs a fixed number of derandomized examples (about 25 s
in all on a 2-vCPU VM). ``make fuzz FUZZ_SECONDS=600`` (``CLUTCH_FUZZ_SECONDS``) shares the
time among the targets instead, in chunks of fresh examples, each chunk seeded from
``CLUTCH_FUZZ_SEED`` (random unless given) + its number, and prints the examples tried;
a failure prints hypothesis' falsifying example, the chunk's seed
(``make fuzz FUZZ_SECONDS=... FUZZ_SEED=<seed> FUZZ_TARGET=<target>`` replays it), and,
for a log, writes the file to ``CLUTCH_FUZZ_OUT`` (``fuzz-out/``) for
``clutch-gateway replay`` or ``check`` to reproduce.
"""

from __future__ import annotations

import gzip
import os
import re
import secrets
import sys
import time
from collections.abc import Callable, Mapping
from functools import cache
from pathlib import Path
from tempfile import TemporaryDirectory

import can
import pytest
from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st

from clutch_gateway.gateway.config import GatewayConfig
from clutch_gateway.gateway.core import GatewayCore
from clutch_gateway.gateway.errors import LogError
from clutch_gateway.gateway.logcheck import check_log
from clutch_gateway.gateway.logs import CANDUMP_LINE
from clutch_gateway.gateway.replay import MAX_GAP, replay

from .conftest import QUIET, RIG_ORDER, EchoPS4
from .strategies import CODECS, DB
from .test_properties_decode import logcheck_property, monitor_property
from .watchdog import watchdog

FUZZ_SECONDS = float(os.environ.get("CLUTCH_FUZZ_SECONDS") or 0.0)
FUZZ_TARGET = os.environ.get("CLUTCH_FUZZ_TARGET") or None
FUZZ_OUT = Path(os.environ.get("CLUTCH_FUZZ_OUT") or "fuzz-out")
#: Examples per seeded chunk of a time-boxed run: a failure is replayed by its chunk's seed.
CHUNK = 25
RATE_HZ = 1000.0
#: Longest one log may take through two replays and a check, s: a silence of MAX_GAP is
#: 60 000 ticks, a few seconds; far longer is a hang.
EXAMPLE_LIMIT = 60.0

#: Log suffix of each log target; ``raw.blf`` is a BLF without zlib, whose records lie open.
LOG_TARGETS: Mapping[str, str] = {
    "candump": ".log", "asc": ".asc", "csv": ".csv", "trc": ".trc", "blf": ".blf", "blf-raw": ".blf",
    "sqlite": ".db", "candump-gz": ".log.gz",
}

#: Pieces of the formats' syntax, and of numbers that are no time, for insertions.
TOKENS = (
    b"nan", b"inf", b"-inf", b"-", b"+", b".", b"#", b"##", b"#R", b"R", b"r8", b"\n", b"\r", b"\r\n",
    b" ", b"  ", b"\t", b",", b";", b"(", b")", b"=", b"9" * 24, b"1" * 400, b"1e308", b"0x", b"\x00",
    b"\xff\xfe", b"\xc3", b"\xe2\x82", b"CANFD", b"Rx", b"Tx", b"DT", b"FD", b"RR", b"ErrorFrame",
    b"d 8", b"d 64", b"Start of measurement", b"1FFFFFFF", b"20000000", b"7FF", b"800", b"00" * 32,
    b"$STARTTIME=", b"$COLUMNS=", b"date ", b"base hex", b"LOGG", b"LOBJ", b"\xff\xff\xff\x7f",
)

#: What replay and check may raise: the file and a place in it, or that it ended early.
_PLACE = r"(, line \d+|, frame \d+|, after frame \d+|: input ended early): "


def _whole_file(err: LogError, path: Path) -> bool:
    """Whether ``err`` is about the whole file, what ``skip_bad`` does not skip: it cannot be
    opened, holds no record, or carries the rig's frames on several channels."""
    text = str(err)
    return text.startswith((f"cannot read {path}: ", f"{path} holds no CAN frames", f"{path}: rig frames "))


def _rig_traffic() -> list[can.Message]:
    """30 ms of sealed rig frames, and an unknown, an extended, an error, a remote and an FD frame."""
    counters = dict.fromkeys(RIG_ORDER, 0)
    frames = []
    for k in range(30):
        for i, name in enumerate(RIG_ORDER):
            if name == "RIG_Speeds" and k % 10:
                continue
            codec = CODECS[name]
            payload = codec.encode_one(QUIET[name], counters[name])
            frames.append(can.Message(timestamp=1.0 + k * 1e-3 + i * 5e-5, arbitration_id=codec.frame_id,
                                      is_extended_id=False, data=payload, channel=0))
            counters[name] = (counters[name] + 1) % 16
    t = 1.0155
    frames += [
        can.Message(timestamp=t, arbitration_id=0x7FF, is_extended_id=False, data=bytes(8), channel=0),
        can.Message(timestamp=t, arbitration_id=0x1234567, is_extended_id=True, data=bytes(3), channel=0),
        can.Message(timestamp=t, is_error_frame=True, channel=0, dlc=0),
        can.Message(timestamp=t, arbitration_id=0x110, is_extended_id=False, is_remote_frame=True, dlc=8,
                    channel=0),
        can.Message(timestamp=t, arbitration_id=0x111, is_extended_id=False, is_fd=True, data=bytes(12),
                    channel=0),
    ]
    return sorted(frames, key=lambda m: m.timestamp)


@cache
def seed_log(target: str) -> bytes:
    """The valid log a target mutates, as python-can writes it."""
    suffix = LOG_TARGETS[target]
    with TemporaryDirectory() as tmp:
        path = Path(tmp) / f"seed{suffix.removesuffix('.gz')}"
        options = {"compression_level": 0} if target == "blf-raw" else {}
        with can.Logger(str(path), **options) as writer:
            for msg in _rig_traffic():
                writer.on_message_received(msg)
        raw = path.read_bytes()
    return gzip.compress(raw, mtime=0) if suffix.endswith(".gz") else raw


@st.composite
def mutated(draw: st.DrawFn, original: bytes) -> bytes:
    """``original`` after 1..6 byte-wise mutations."""
    data = bytearray(original)
    for _ in range(draw(st.integers(1, 6), label="mutations")):
        op = draw(st.sampled_from(["set", "cut", "insert", "insert", "duplicate line", "digit", "truncate"]))
        at = draw(st.integers(0, max(len(data) - 1, 0)), label="at")
        if op == "set" and data:
            data[at] = draw(st.integers(0, 255))
        elif op == "cut":
            del data[at : at + draw(st.integers(1, 40))]
        elif op == "insert":
            data[at:at] = draw(st.one_of(st.sampled_from(TOKENS), st.binary(min_size=1, max_size=8)))
        elif op == "duplicate line":
            start = data.rfind(b"\n", 0, at) + 1
            end = data.find(b"\n", at)
            line = data[start : (end + 1 if end >= 0 else len(data))]
            data[start:start] = line * draw(st.integers(1, 3))
        elif op == "digit":
            digit = re.compile(rb"\d").search(data, at)
            if digit is not None:
                data[digit.start()] = draw(st.sampled_from(b"0123456789"))
        else:
            del data[at:]
    return bytes(data)


def candump_grammar() -> st.SearchStrategy[bytes]:
    """Candump files whose lines pass the line check: its regular expression, drawn from."""
    line = st.from_regex(CANDUMP_LINE, fullmatch=True).map(lambda s: s + "\n")
    good = st.sampled_from(seed_log("candump").decode().splitlines(keepends=True))
    return st.lists(st.one_of(line, good), min_size=1, max_size=12).map(lambda ls: "".join(ls).encode())


def _names_its_place(err: LogError, path: Path) -> None:
    text = str(err)
    assert re.match(re.escape(str(path)) + _PLACE, text) or _whole_file(err, path), text


def _core() -> GatewayCore:
    # The estimates are not what is fuzzed here: the test estimator keeps each replay cheap.
    config = GatewayConfig(rate_hz=RATE_HZ)
    return GatewayCore(DB, config, estimator_instances={c: EchoPS4(c, RATE_HZ, config) for c in "AB"})


def log_property(path: Path) -> None:
    """What replay (strict, lenient) and check make of the log at ``path``, as the module says."""
    strict_error: LogError | None = None
    try:
        strict = replay(path, None, GatewayConfig(rate_hz=RATE_HZ), core=_core())
    except LogError as err:
        _names_its_place(err, path)
        strict_error = err
    else:
        assert strict.bad_records == 0 and not strict.truncated
        assert strict.end - strict.start <= MAX_GAP * max(strict.frames_in - 1, 0)
        assert strict.ticks <= (strict.end - strict.start) * RATE_HZ + 2
        assert strict.counts.estimator_errors == 0
    try:
        lenient = replay(path, None, GatewayConfig(rate_hz=RATE_HZ, skip_bad=True), core=_core())
    except LogError as err:
        # The strict replay raised too: the same error, or one at a bad record before it.
        assert _whole_file(err, path), str(err)
        assert strict_error is not None, f"lenient replay raised {err}, the strict one did not"
    else:
        if strict_error is None:
            assert (lenient.bad_records, lenient.frames_in) == (0, strict.frames_in)
        else:
            assert lenient.bad_records >= 1, f"strict replay raised {strict_error}, lenient counted nothing"
    try:
        check_log(DB, path)
    except LogError as err:
        _names_its_place(err, path)
        assert strict_error is not None, f"check raised {err}, replay did not"


def _log_body(target: str, tmp: Path) -> Callable[[st.DataObject], None]:
    suffix = LOG_TARGETS.get(target, ".log")
    source = candump_grammar() if target == "candump-grammar" else mutated(seed_log(target))

    def body(data: st.DataObject) -> None:
        path = tmp / f"fuzz{suffix}"
        path.write_bytes(data.draw(source, label="log"))
        try:
            with watchdog(EXAMPLE_LIMIT):
                log_property(path)
        except Exception:
            FUZZ_OUT.mkdir(exist_ok=True)
            kept = FUZZ_OUT / f"{target}{suffix}"
            kept.write_bytes(path.read_bytes())
            print(f"fuzz {target}: failing log kept as {kept} "
                  f"(clutch-gateway replay {kept}; clutch-gateway check {kept})", file=sys.stderr)
            raise

    return body


TARGETS = ("frames", "check-frames", *LOG_TARGETS, "candump-grammar")
#: Examples per target under ``make test``: the log targets run replay twice and check once.
CI_EXAMPLES = {"frames": 60, "check-frames": 60, "candump-grammar": 40}
CI_LOG_EXAMPLES = 300


def _body(target: str, tmp: Path) -> Callable[[st.DataObject], None]:
    if target == "frames":
        return monitor_property
    if target == "check-frames":
        return logcheck_property
    return _log_body(target, tmp)


def _fuzz(target: str, body: Callable[[st.DataObject], None], seconds: float, first_seed: int) -> None:
    """Run ``body`` on fresh examples in seeded chunks of :data:`CHUNK` until ``seconds`` are up."""
    tried = 0

    def counted(data: st.DataObject) -> None:
        nonlocal tried
        tried += 1
        body(data)

    start = time.perf_counter()
    chunk_seed = first_seed
    while time.perf_counter() - start < seconds:
        run = settings(
            max_examples=CHUNK,
            derandomize=False,
            database=None,
            deadline=None,
            print_blob=True,
            suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
        )(seed(chunk_seed)(given(data=st.data())(counted)))
        try:
            run()
        except Exception:
            print(f"\nfuzz {target}: FAILED in the chunk of seed {chunk_seed}; replay it with "
                  f"make fuzz FUZZ_SECONDS=1 FUZZ_SEED={chunk_seed} FUZZ_TARGET={target}", file=sys.stderr)
            raise
        chunk_seed += 1
    elapsed = time.perf_counter() - start
    print(f"fuzz {target}: {tried} examples in {elapsed:.1f} s ({tried / elapsed:.0f}/s), "
          f"seeds {first_seed}..{chunk_seed - 1}", file=sys.stderr)


@pytest.mark.parametrize("target", TARGETS)
def test_fuzz(target: str, tmp_path: Path) -> None:
    if FUZZ_TARGET is not None and target != FUZZ_TARGET:
        pytest.skip(f"CLUTCH_FUZZ_TARGET={FUZZ_TARGET}")
    body = _body(target, tmp_path)
    if FUZZ_SECONDS > 0:
        first_seed = int(os.environ.get("CLUTCH_FUZZ_SEED") or secrets.randbelow(2**31))
        shares = 1 if FUZZ_TARGET is not None else len(TARGETS)
        _fuzz(target, body, FUZZ_SECONDS / shares, first_seed)
        return
    examples = CI_EXAMPLES.get(target, CI_LOG_EXAMPLES)
    settings(max_examples=examples)(given(data=st.data())(body))()
