"""Target clutch-pressure trajectories, as data.

A trajectory is a TOML file (shipped ones in ``gateway/trajectories/``, or the path of
your own), one piecewise-linear target per clutch, in SI units, on the controller's time
(0 at the gateway's first tick)::

    [meta]
    name = "engage-disengage"
    description = "clutch A engaged and released, then clutch B"

    [clutch.A]
    t = [0.0, 0.2, 0.2, 0.24, 0.24, 0.4]      # s; a time given twice is a step
    pressure = [0.0, 0.0, 1.2e6, 1.2e6, 1.2e5, 1.2e5]   # Pa

    [clutch.A.phases]                          # optional named windows [t0, t1], s
    fast_fill = [0.2, 0.24]
    fill_hold = [0.24, 0.4]

Between breakpoints the target is linear; at a time given twice it steps to the second
value; before 0 and after the last breakpoint the controller is off. A target of 0 Pa
means *vent*: the controller is off (0 A) there. A clutch the file does not name is
off throughout. Two phase names have a meaning for the closed-loop report: the
``fast_fill`` window is not judged for tracking (it is a fill command, the pressure is
not meant to follow it), and the overshoot at the end of the fill is the largest
``PS3 - target`` over ``fill_hold``.
"""

from __future__ import annotations

import itertools
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from types import MappingProxyType

import numpy as np
from numpy.typing import NDArray

from clutch_gateway.gateway.errors import ConfigError
from clutch_gateway.gateway.estimators.base import CLUTCHES

#: Package of the shipped trajectories.
TRAJECTORY_PACKAGE = "clutch_gateway.gateway.trajectories"
#: Largest target accepted, Pa: above the line pressure of any rig this project models.
MAX_PRESSURE = 3.0e6
#: Longest trajectory accepted, s.
MAX_DURATION = 3600.0
#: Phases with a meaning for the report (module docstring).
FAST_FILL, FILL_HOLD = "fast_fill", "fill_hold"


class TrajectoryError(ConfigError):
    """A trajectory file is unreadable or invalid; the message names the file and the key.

    Example scenarios: times that decrease; a negative pressure; a phase outside the
    trajectory; an unknown clutch or key.
    """


@dataclass(frozen=True)
class Profile:
    """One clutch's target: breakpoints (s, Pa) and named phases (s)."""

    t: tuple[float, ...]
    pressure: tuple[float, ...]
    phases: Mapping[str, tuple[float, float]]

    @property
    def end(self) -> float:
        """Time of the last breakpoint, s."""
        return self.t[-1]

    def sample(self, times: NDArray[np.float64]) -> NDArray[np.float64]:
        """The target at ``times`` (s), Pa; NaN outside ``[0, end]`` (the controller is off).

        At a time given twice the value after the step holds (right-continuous).
        """
        t = np.asarray(self.t)
        p = np.asarray(self.pressure)
        times = np.asarray(times, dtype=np.float64)
        # The segment each time lies in: the last breakpoint at or before it.
        i = np.clip(np.searchsorted(t, times, side="right") - 1, 0, len(t) - 1)
        j = np.minimum(i + 1, len(t) - 1)
        span = t[j] - t[i]
        frac = np.divide(times - t[i], span, out=np.zeros_like(times), where=span > 0)
        out = p[i] + frac * (p[j] - p[i])
        out[(times < 0.0) | (times > t[-1])] = np.nan
        return np.asarray(out)


@dataclass(frozen=True)
class Trajectory:
    """A validated trajectory: a profile per clutch it names."""

    name: str
    description: str
    clutches: Mapping[str, Profile]
    origin: str

    @property
    def end(self) -> float:
        """Time the last clutch's profile ends, s."""
        return max(p.end for p in self.clutches.values())


def _fail(origin: str, where: str, what: str) -> TrajectoryError:
    return TrajectoryError(f"trajectory {origin}: {where}: {what}")


def _numbers(origin: str, where: str, raw: object) -> tuple[float, ...]:
    if not isinstance(raw, list) or not raw:
        raise _fail(origin, where, "expected a non-empty list of numbers")
    out = []
    for k, x in enumerate(raw):
        if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
            raise _fail(origin, f"{where}[{k}]", f"expected a finite number, got {x!r}")
        out.append(float(x))
    return tuple(out)


def _profile(origin: str, clutch: str, raw: object) -> Profile:
    where = f"clutch.{clutch}"
    if not isinstance(raw, dict):
        raise _fail(origin, where, "expected a table with t, pressure and optionally phases")
    unknown = raw.keys() - {"t", "pressure", "phases"}
    if unknown:
        raise _fail(origin, where, f"unknown key(s) {', '.join(sorted(unknown))}")
    for key in ("t", "pressure"):
        if key not in raw:
            raise _fail(origin, where, f"missing {key}")
    t = _numbers(origin, f"{where}.t", raw["t"])
    p = _numbers(origin, f"{where}.pressure", raw["pressure"])
    if len(t) != len(p):
        raise _fail(origin, where, f"t has {len(t)} values, pressure {len(p)}")
    if t[0] != 0.0:
        raise _fail(origin, f"{where}.t[0]", f"must be 0 (the controller's start), got {t[0]:g}")
    for k, (a, b) in enumerate(itertools.pairwise(t), start=1):
        if b < a:
            raise _fail(origin, f"{where}.t[{k}]", f"{b:g} s comes after {a:g} s: times must not decrease")
    for k in range(2, len(t)):
        if t[k - 2] == t[k - 1] == t[k]:
            raise _fail(
                origin, f"{where}.t[{k}]", f"{t[k]:g} s given three times (a step is a time given twice)"
            )
    if t[-1] > MAX_DURATION:
        raise _fail(origin, f"{where}.t", f"ends at {t[-1]:g} s, beyond {MAX_DURATION:g} s")
    for k, x in enumerate(p):
        if not 0.0 <= x <= MAX_PRESSURE:
            raise _fail(origin, f"{where}.pressure[{k}]", f"{x:g} Pa outside [0, {MAX_PRESSURE:g}] Pa")
    phases_raw = raw.get("phases", {})
    if not isinstance(phases_raw, dict):
        raise _fail(origin, f"{where}.phases", "expected a table of [t0, t1] windows")
    phases = {}
    for name, window in phases_raw.items():
        w = _numbers(origin, f"{where}.phases.{name}", window)
        if len(w) != 2 or not 0.0 <= w[0] < w[1] <= t[-1]:
            raise _fail(
                origin,
                f"{where}.phases.{name}",
                f"expected [t0, t1] with 0 <= t0 < t1 <= {t[-1]:g} s, got {list(w)}",
            )
        phases[str(name)] = (w[0], w[1])
    return Profile(t, p, MappingProxyType(phases))


def parse_trajectory(text: str, origin: str) -> Trajectory:
    """Parse and validate the TOML ``text`` of a trajectory named ``origin``.

    Raises
    ------
    TrajectoryError
        For anything that is not a valid trajectory, in one line naming the key.
    """
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise TrajectoryError(f"trajectory {origin}: not valid TOML: {err}") from err
    unknown = doc.keys() - {"meta", "clutch"}
    if unknown:
        raise _fail(origin, "top level", f"unknown table(s) {', '.join(sorted(unknown))}")
    meta = doc.get("meta", {})
    if (
        not isinstance(meta, dict)
        or not isinstance(meta.get("name"), str)
        or not isinstance(meta.get("description"), str)
    ):
        raise _fail(origin, "meta", "needs the strings name and description")
    extra = meta.keys() - {"name", "description"}
    if extra:
        raise _fail(origin, "meta", f"unknown key(s) {', '.join(sorted(extra))}")
    clutches = doc.get("clutch")
    if not isinstance(clutches, dict) or not clutches:
        raise _fail(origin, "clutch", "needs at least one table [clutch.A] or [clutch.B]")
    bad = clutches.keys() - set(CLUTCHES)
    if bad:
        raise _fail(
            origin,
            "clutch",
            f"unknown clutch(es) {', '.join(sorted(bad))} (the rig has {', '.join(CLUTCHES)})",
        )
    profiles = {c: _profile(origin, c, clutches[c]) for c in CLUTCHES if c in clutches}
    return Trajectory(meta["name"], meta["description"], MappingProxyType(profiles), origin)


def shipped_trajectories() -> list[str]:
    """Names of the shipped trajectories (``gateway/trajectories/*.toml``), sorted."""
    folder = resources.files(TRAJECTORY_PACKAGE)
    return sorted(p.name.removesuffix(".toml") for p in folder.iterdir() if p.name.endswith(".toml"))


def load_trajectory(name_or_path: str | Path) -> Trajectory:
    """A shipped trajectory by name (``engage-disengage``) or a file by path.

    Raises
    ------
    TrajectoryError
        If it cannot be found or read, or is invalid.
    """
    text_name = str(name_or_path)
    if not text_name.endswith(".toml") and "/" not in text_name and text_name in shipped_trajectories():
        res = resources.files(TRAJECTORY_PACKAGE) / f"{text_name}.toml"
        return parse_trajectory(res.read_text(encoding="utf-8"), f"gateway/trajectories/{text_name}.toml")
    path = Path(name_or_path)
    if not path.suffix and not path.exists():
        raise TrajectoryError(
            f"trajectory {text_name!r}: no such shipped trajectory ({', '.join(shipped_trajectories())}) "
            "or file"
        )
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise TrajectoryError(f"trajectory {path}: cannot read it: {err}") from err
    return parse_trajectory(text, str(path))
