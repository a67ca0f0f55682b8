"""The estimator seam as a plug-in: no import cycle, a light seam, a third-party estimator by entry point."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import can
import cantools
import pytest

from clutch_gateway.gateway.config import load_config
from clutch_gateway.gateway.errors import ConfigError
from clutch_gateway.gateway.estimators.registry import ENTRY_POINT_GROUP, Registry

from .conftest import RigFrames, write_distribution

ROOT = Path(__file__).resolve().parents[2]
#: The project's own top-level packages.
PACKAGES = ("calib", "dbc", "gateway", "hil", "plant")
NAMESPACE = "clutch_gateway"
HEAVY = ("numba", "filterpy", "scipy")


def _module_name(path: Path) -> str:
    """The installed name of the module at ``path``: its folder under the namespace."""
    parts = [NAMESPACE, *path.relative_to(ROOT).with_suffix("").parts]
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _runtime_imports(tree: ast.Module) -> Iterator[ast.Import | ast.ImportFrom]:
    """Imports run when the module is imported: module level, ``if``/``try`` included,
    ``if TYPE_CHECKING:`` blocks and function and class bodies left out."""
    todo: list[ast.stmt] = list(tree.body)
    while todo:
        node = todo.pop()
        if isinstance(node, ast.Import | ast.ImportFrom):
            yield node
        elif isinstance(node, ast.If):
            if not (isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING"):
                todo += node.body
            todo += node.orelse
        elif isinstance(node, ast.Try):
            todo += node.body + node.orelse + node.finalbody + [s for h in node.handlers for s in h.body]


def import_graph() -> dict[str, set[str]]:
    """Module -> the project's modules it imports at module level."""
    files = {_module_name(p): p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in files.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        edges: set[str] = set()
        for node in _runtime_imports(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*up, base] if base else up)
                # ``from pkg import sub`` imports the submodule; ``from pkg import name``, pkg.
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in files else base for a in node.names]
            edges |= {t for t in targets if t in files and t != name}
        graph[name] = edges
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a list of modules (first == last), or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return [*stack[stack.index(nxt):], nxt]
            if nxt not in state and (found := visit(nxt)) is not None:
                return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (found := visit(node)) is not None:
            return found
    return None


def test_the_cycle_finder_finds_the_cycle_the_estimators_had() -> None:
    # Before: the package imported every estimator, each imported ``register`` from it.
    old = {"gateway.estimators": {"gateway.estimators.iss"}, "gateway.estimators.iss": {"gateway.estimators"}}
    assert find_cycle(old) == ["gateway.estimators", "gateway.estimators.iss", "gateway.estimators"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycle_among_the_projects_modules() -> None:
    graph = import_graph()
    assert "clutch_gateway.gateway.estimators.registry" in graph["clutch_gateway.gateway.config"]
    assert find_cycle(graph) is None


def test_the_seam_and_the_configuration_import_no_estimator() -> None:
    code = (
        "import sys\n"
        "import clutch_gateway.gateway.estimators.base, clutch_gateway.gateway.estimators.registry\n"
        "import clutch_gateway.gateway.inputs, clutch_gateway.gateway.config\n"
        "from clutch_gateway.gateway.config import load_config\n"
        "from clutch_gateway.gateway.estimators import registered\n"
        "load_config({'estimator': 'A=ukf,B=iss'})\n"
        "assert 'iss (clutch B)' in ' '.join(f'{s.name} (clutch {\"/\".join(sorted(s.clutches))})' "
        "for s in registered().values())\n"
        f"print(sorted(m for m in sys.modules if m.split('.')[0] in {HEAVY!r} or m.startswith("
        "'clutch_gateway.gateway.estimators.')\n"
        "    and m.rsplit('.', 1)[1] in ('ukf', 'iss', 'smo', 'valve', 'model')))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


DUMMY = '''
from clutch_gateway.gateway.estimators.base import ClutchInputs, Estimator, Source, StepOutput
from clutch_gateway.gateway.estimators.options import OptionTable


class Dummy(Estimator):
    """dummy: a constant pressure from another package."""

    source = Source.MODEL
    requires = frozenset({"current"})
    clutches = ("A",)
    default_rate_hz = 500.0
    option_schema = OptionTable({"level": float})

    def _step(self, inputs: ClutchInputs, dt: float) -> StepOutput:
        return StepOutput(float(self.context_level), 1e3)

    def __init__(self, clutch, rate_hz, context):
        super().__init__(clutch, rate_hz, context)
        self.context_level = float(context.options.get("level", 0.25e6))
'''


@pytest.fixture
def dummy_site(tmp_path: Path) -> dict[str, str]:
    """A distribution ``dummy-estimator`` in a folder, and the environment that puts it on sys.path."""
    site = write_distribution(tmp_path / "site", "dummy-estimator", {"dummy": "dummy_estimator:Dummy"})
    (site / "dummy_estimator.py").write_text(DUMMY, encoding="utf-8")
    path = os.pathsep.join(filter(None, [str(site), os.environ.get("PYTHONPATH")]))
    return os.environ | {"PYTHONPATH": path}


def _rig_log(rig: RigFrames, path: Path, ticks: int = 40) -> Path:
    with can.Logger(str(path)) as writer:
        for k in range(ticks):
            for m in rig.tick(k, 1.0 + k * 1e-3):
                writer.on_message_received(m)
    return path


def test_a_third_party_estimator_runs_in_replay(
    tmp_path: Path, rig: RigFrames, db: cantools.database.can.Database, dummy_site: dict[str, str]
) -> None:
    src, out = _rig_log(rig, tmp_path / "in.log"), tmp_path / "out.log"
    toml = tmp_path / "gw.toml"
    toml.write_text("[options.dummy]\nlevel = 300000.0\n", encoding="utf-8")
    run = subprocess.run(
        [sys.executable, "-m", "clutch_gateway.gateway", "replay", str(src), "--estimator", "A=dummy,B=model",
         "--config", str(toml), "--out", str(out)],
        capture_output=True, text=True, env=dummy_site, check=False,
    )
    assert run.returncode == 0, run.stderr
    msg = db.get_message_by_name("TCU_EstimateA")
    with can.LogReader(str(out)) as reader:
        sent = [msg.decode(m.data) for m in reader if m.arbitration_id == msg.frame_id]
    # 40 ms of log at the dummy's 500 Hz on a 1 kHz loop: a frame every other tick.
    assert 15 <= len(sent) <= 25
    assert {str(d["Source"]) for d in sent} == {"model"}
    valued = [d["ClutchPressure"] for d in sent if str(d["Status"]) in ("ok", "degraded")]
    assert len(valued) >= len(sent) - 2 and valued == pytest.approx([0.3] * len(valued), abs=1e-4)
    help_text = subprocess.run([sys.executable, "-m", "clutch_gateway.gateway", "replay", "--help"],
                               capture_output=True,
                               text=True, env=dummy_site, check=True).stdout
    assert "dummy (clutch A): dummy: a constant pressure from another package" in " ".join(help_text.split())


def test_a_third_party_estimators_options_are_checked_at_start_up(
    tmp_path: Path, dummy_site: dict[str, str]
) -> None:
    toml = tmp_path / "gw.toml"
    toml.write_text("[options.dummy]\nlevle = 1.0\n", encoding="utf-8")
    run = subprocess.run(
        [sys.executable, "-m", "clutch_gateway.gateway", "replay", str(tmp_path / "absent.log"),
         "--config", str(toml)],
        capture_output=True, text=True, env=dummy_site, check=False,
    )
    assert run.returncode == 1
    expected = f"error: options.dummy: unknown key 'levle' (known: level) (from file {toml})"
    assert run.stderr.strip() == expected


def test_an_entry_point_that_cannot_load_is_a_config_error(tmp_path: Path,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    site = write_distribution(tmp_path, "broken-estimator", {"broken": "no_such_module:Broken"})
    monkeypatch.syspath_prepend(str(site))
    registry = Registry(group=ENTRY_POINT_GROUP)
    assert registry.names() == ["broken"]
    with pytest.raises(ConfigError, match=r"estimator 'broken': cannot load entry point broken = "
                                          r"'no_such_module:Broken' of broken-estimator"):
        load_config({"estimator": "broken"}, registry=registry)
