"""Hypothesis strategies of CAN frames for the gateway's property tests and fuzz targets.

Frames are drawn inside a test (``st.data()``) because a counter that runs on from frame
to frame is what lets a drawn sequence reach the E2E receiver's accepting branch: an
arbitrary ``id#data`` passes a CRC check once in 256 tries and a counter check rarely.
"""

from __future__ import annotations

from collections.abc import Mapping

import can
from hypothesis import strategies as st

from clutch_gateway.dbc import load_database
from clutch_gateway.dbc.codec import MessageCodec

DB = load_database()
CODECS: Mapping[str, MessageCodec] = {m.name: MessageCodec(m) for m in DB.messages}
BY_ID: Mapping[int, MessageCodec] = {c.frame_id: c for c in CODECS.values()}

#: Every payload length a CAN controller delivers: classic 0..8, CAN FD up to 64.
FRAME_LENGTHS = (*range(9), 12, 16, 20, 24, 32, 48, 64)

#: Time steps between drawn frames, s: same instant, within a tick, about the rig's
#: periods, and silences past the timeouts.
GAPS = (0.0, 5e-5, 1e-3, 4.9e-3, 1e-2, 0.05, 1.0)


def in_range(codec: MessageCodec) -> st.SearchStrategy[dict[str, float]]:
    """Values of every data signal of ``codec`` inside its DBC range, edges included."""
    ranges = codec.ranges()
    return st.fixed_dictionaries(
        {name: st.one_of(st.sampled_from([lo, hi]), st.floats(lo, hi)) for name, (lo, hi) in ranges.items()}
    )


def sealed(data: st.DataObject, codec: MessageCodec, counter: int) -> bytes:
    """A frame of ``codec`` with drawn in-range values, sealed with ``counter``."""
    return codec.encode_one(data.draw(in_range(codec), label=f"{codec.name} values"), counter)


def frame(data: st.DataObject, t: float, counters: dict[int, int]) -> can.Message:
    """One arbitrary frame at ``t``; ``counters`` keeps a running E2E counter per DBC ID.

    The ID is one of the DBC's, any standard or any extended one; the frame a data,
    remote, error or CAN FD frame; the payload sealed with the next counter, the same one
    again, one further on or any counter, sealed then one bit flipped, sealed then cut or
    lengthened, or bytes of any controller length.
    """
    space = data.draw(st.sampled_from(["dbc"] * 4 + ["standard", "extended"]), label="id space")
    ident = data.draw(
        {"dbc": st.sampled_from(sorted(BY_ID)), "standard": st.integers(0, 0x7FF),
         "extended": st.integers(0, 0x1FFFFFFF)}[space],
        label="id",
    )
    # Mostly what the checks are for: standard data frames; the rest are counted and dropped.
    extended = data.draw(st.sampled_from([False] * 4 + [True]), label="extended") if ident <= 0x7FF else True
    kind = data.draw(st.sampled_from(["data"] * 8 + ["remote", "error", "fd"]), label="kind")
    codec = BY_ID.get(ident)
    how = data.draw(
        st.sampled_from(["next"] * 4 + ["repeat", "skip", "any counter", "flipped", "cut", "bytes"]),
        label="payload",
    )
    if codec is not None and how != "bytes":
        step = {"next": 1, "repeat": 0, "skip": data.draw(st.integers(2, 15), label="skip")}.get(how)
        if step is None:
            counter = data.draw(st.integers(0, 15), label="counter")
        else:
            counter = (counters.get(ident, -1) + step) % 16
        counters[ident] = counter
        payload = bytearray(sealed(data, codec, counter))
        if how == "flipped":
            bit = data.draw(st.integers(0, 63), label="bit")
            payload[bit // 8] ^= 1 << (bit % 8)
        elif how == "cut" and data.draw(st.booleans(), label="shorter"):
            payload = payload[: data.draw(st.integers(0, 7), label="cut")]
        elif how == "cut":
            payload += b"\0"
    else:
        size = data.draw(st.sampled_from(FRAME_LENGTHS), label="length")
        payload = bytearray(data.draw(st.binary(min_size=size, max_size=size), label="bytes"))
    remote = kind == "remote"
    return can.Message(
        timestamp=t,
        arbitration_id=ident,
        is_extended_id=extended,
        is_remote_frame=remote,
        is_error_frame=kind == "error",
        is_fd=kind == "fd",
        dlc=data.draw(st.integers(0, 8), label="dlc") if remote else len(payload),
        data=None if remote else payload,
        check=False,
    )


def frame_list(data: st.DataObject, max_size: int = 60) -> list[can.Message]:
    """1..``max_size`` arbitrary frames at non-decreasing times from 0."""
    counters: dict[int, int] = {}
    t, out = 0.0, []
    for _ in range(data.draw(st.integers(1, max_size), label="frames")):
        t += data.draw(st.sampled_from(GAPS), label="gap")
        out.append(frame(data, t, counters))
    return out
