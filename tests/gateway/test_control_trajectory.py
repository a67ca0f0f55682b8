"""Trajectory files: the format, and a one-line error naming the key for each bad file (issue 15)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from clutch_gateway.gateway.cli import main
from clutch_gateway.gateway.control.trajectory import (
    TrajectoryError,
    load_trajectory,
    parse_trajectory,
    shipped_trajectories,
)

HEAD = '[meta]\nname = "t"\ndescription = "test"\n'


def test_steps_ramps_and_off_outside() -> None:
    traj = parse_trajectory(
        HEAD + "[clutch.A]\nt = [0.0, 0.1, 0.1, 0.3]\npressure = [0.0, 0.0, 2e5, 4e5]\n", "t.toml"
    )
    p = traj.clutches["A"].sample(np.array([-0.01, 0.05, 0.1, 0.2, 0.3, 0.31]))
    assert np.isnan(p[0]) and np.isnan(p[-1])
    # At a time given twice the value after the step holds.
    assert list(p[1:5]) == pytest.approx([0.0, 2e5, 3e5, 4e5])
    assert traj.end == pytest.approx(0.3)


def test_shipped_names_and_paths(tmp_path: Path) -> None:
    assert {"engage-disengage", "shift-1-2"} <= set(shipped_trajectories())
    own = tmp_path / "own.toml"
    own.write_text(HEAD + "[clutch.B]\nt = [0.0, 1.0]\npressure = [1e5, 1e5]\n")
    assert set(load_trajectory(own).clutches) == {"B"}
    assert load_trajectory(str(own)).origin == str(own)


BAD = {
    "not TOML": ("[meta\n", r"not valid TOML"),
    "unknown table": (
        HEAD + "[clutches.A]\nt = [0.0]\npressure = [0.0]\n",
        r"top level: unknown table\(s\) clutches",
    ),
    "no meta": ("[clutch.A]\nt = [0.0]\npressure = [0.0]\n", r"meta: needs the strings name and description"),
    "no clutch": (HEAD, r"clutch: needs at least one table"),
    "unknown clutch": (HEAD + "[clutch.C]\nt = [0.0]\npressure = [0.0]\n", r"clutch: unknown clutch\(es\) C"),
    "unknown key": (
        HEAD + "[clutch.A]\nt = [0.0]\npressure = [0.0]\nv = [1]\n",
        r"clutch\.A: unknown key\(s\) v",
    ),
    "missing pressure": (HEAD + "[clutch.A]\nt = [0.0]\n", r"clutch\.A: missing pressure"),
    "lengths": (
        HEAD + "[clutch.A]\nt = [0.0, 1.0]\npressure = [0.0]\n",
        r"clutch\.A: t has 2 values, pressure 1",
    ),
    "not from 0": (
        HEAD + "[clutch.A]\nt = [0.5, 1.0]\npressure = [0.0, 1.0]\n",
        r"clutch\.A\.t\[0\]: must be 0",
    ),
    "decreasing": (
        HEAD + "[clutch.A]\nt = [0.0, 0.3, 0.2]\npressure = [0.0, 1.0, 1.0]\n",
        r"clutch\.A\.t\[2\]: 0\.2 s comes after 0\.3 s",
    ),
    "thrice": (
        HEAD + "[clutch.A]\nt = [0.0, 0.2, 0.2, 0.2]\npressure = [0.0, 1.0, 2.0, 3.0]\n",
        r"clutch\.A\.t\[3\]: 0\.2 s given three times",
    ),
    "negative pressure": (
        HEAD + "[clutch.A]\nt = [0.0, 1.0]\npressure = [0.0, -1e5]\n",
        r"clutch\.A\.pressure\[1\]: -100000 Pa outside \[0, 3e\+06\] Pa",
    ),
    "above 3 MPa": (
        HEAD + "[clutch.A]\nt = [0.0, 1.0]\npressure = [0.0, 1.2e7]\n",
        r"clutch\.A\.pressure\[1\]: 1\.2e\+07 Pa outside",
    ),
    "not a number": (
        HEAD + '[clutch.A]\nt = [0.0, "1"]\npressure = [0.0, 0.0]\n',
        r"clutch\.A\.t\[1\]: expected a finite number",
    ),
    "nan": (
        HEAD + "[clutch.A]\nt = [0.0, 1.0]\npressure = [0.0, nan]\n",
        r"clutch\.A\.pressure\[1\]: expected a finite number",
    ),
    "phase outside": (
        HEAD
        + "[clutch.A]\nt = [0.0, 1.0]\npressure = [0.0, 0.0]\n[clutch.A.phases]\nfill_hold = [0.5, 2.0]\n",
        r"clutch\.A\.phases\.fill_hold: expected \[t0, t1\] with 0 <= t0 < t1 <= 1 s",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_a_bad_file_is_one_line_naming_the_key(case: str) -> None:
    text, pattern = BAD[case]
    with pytest.raises(TrajectoryError, match=pattern) as err:
        parse_trajectory(text, "bad.toml")
    assert "\n" not in str(err.value)
    assert str(err.value).startswith("trajectory bad.toml: ")


def test_unknown_names_and_unreadable_files(tmp_path: Path) -> None:
    with pytest.raises(TrajectoryError, match=r"no such shipped trajectory \(engage-disengage, shift-1-2"):
        load_trajectory("engage")
    with pytest.raises(TrajectoryError, match=r"cannot read it"):
        load_trajectory(tmp_path / "missing.toml")


def test_the_command_line_refuses_a_bad_trajectory_in_one_line(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    bad = tmp_path / "bad.toml"
    bad.write_text(BAD["decreasing"][0])
    log = tmp_path / "x.log"
    log.write_text("(0.000000) vcan0 100#0000000000000000\n")
    assert main(["replay", str(log), "--control", str(bad)]) == 1
    err = capsys.readouterr().err.strip()
    assert err == (
        f"error: control: trajectory {bad}: clutch.A.t[2]: 0.2 s comes after 0.3 s: times must not decrease "
        "(from option --control)"
    )


def test_demo_refuses_a_bad_trajectory_before_writing(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "out"
    assert main(["demo", "--duration", "0.1", "--out", str(out), "--control", "engage"]) == 1
    assert capsys.readouterr().err.startswith(
        "error: control: trajectory 'engage': no such shipped trajectory"
    )
    assert not out.exists()
