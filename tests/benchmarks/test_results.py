"""``benchmarks/results.py`` at its tiny setting: every product is made and linked (nothing is timed)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest

from .conftest import load_benchmark

ROOT = Path(__file__).resolve().parents[2]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def results() -> ModuleType:
    return load_benchmark("results")


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(ROOT / "benchmarks" / "results.py"), *args],
                          capture_output=True, text=True, check=False, timeout=1800)


def _readme(path: Path, results: ModuleType) -> Path:
    block = f"{results.README_BEGIN}\nold block\n{results.README_END}"
    path.write_text(f"# A project\n\nbefore\n\n{block}\n\nafter\n")
    return path


def test_the_results_command_makes_every_product_at_its_quick_setting(tmp_path: Path,
                                                                      results: ModuleType) -> None:
    out = tmp_path / "results"
    readme = _readme(tmp_path / "README.md", results)
    done = _run("--quick", "--out", str(out), "--jobs", "2", "--readme", str(readme))
    assert done.returncode == 0, done.stderr[-2000:]
    page = (out / "README.md").read_text()
    assert page.startswith("# Results\n") and "`python benchmarks/results.py --quick" in page
    linked = [line.split("](", 1)[1].rstrip(")") for line in page.splitlines() if line.startswith("![")]
    assert {"iss_shift_nominal.png", "iss_shift_off_nominal.png"} <= set(linked) and len(linked) >= 9
    for name in linked:
        assert (out / name).read_bytes()[:8] == PNG_MAGIC, name
    rows = json.loads((out / "accuracy.json").read_text())
    assert rows and {r["estimator"] for r in rows} >= {"ukf", "model", "valve", "iss", "smo"}
    assert {r["condition"] for r in rows} == {"nominal", "off-nominal"}
    assert "inertia (speeds)" in {r["phase"] for r in rows}
    assert all(math.isfinite(r["rms"]) and 0.0 <= r["within_2std"] <= 1.0 for r in rows if r["ticks"])
    # The papers' table: one line per row, its verdict computed from the measured numbers.
    papers = page.split("### The papers' numbers beside ours", 1)[1]
    lines = [line for line in papers.splitlines() if line.startswith(("| UKF [A]", "| ISS [B]"))]
    assert len(lines) == len(results.PAPER_ROWS)
    step = max(r["peak"] for r in rows if r["estimator"] == "ukf" and r["scenario"] == "step"
               and r["condition"] == "nominal" and r["window"] == "phase" and r["ticks"])
    step_line = next(line for line in lines if "step test" in line)
    assert ("**fails**" in step_line) == (step > 0.1), step_line
    measured = [line for line in lines if "sine" not in line and "30-90 °C" not in line]
    assert all("meets it" in line or "**fails**" in line for line in measured), measured
    # Each benchmark ran to its end, and the table found every figure it looks for.
    performance = page.split("### Performance", 1)[1]
    assert performance.count("#### ") == len(results.PERFORMANCE) and "(exit " not in performance
    assert "not found in the output" not in performance and "| UKF `Estimator.step`" in performance
    # The README's block replaced, the rest of it kept.
    text = readme.read_text()
    assert text.startswith("# A project\n\nbefore\n\n") and text.endswith("\n\nafter\n")
    assert "old block" not in text
    # Every figure the run made is in the README's block too.
    shown = {line.split("](", 1)[1].rstrip(")").rsplit("/", 1)[-1] for line in text.splitlines()
             if line.startswith("![")}
    assert shown == {p.name for p in out.glob("*.png")}, shown
    assert "](results/iss_shift_off_nominal.png)" in text and "| paper | what | theirs | ours |" in text
    assert "| what | ours | baseline (same run) | ratio |" in text
    assert "| scenario | window | oil °C |" in text


def test_only_some_products_keeps_the_other_sections_of_the_page(tmp_path: Path) -> None:
    out = tmp_path / "results"
    assert _run("--quick", "--out", str(out), "--only", "fig11").returncode == 0
    done = _run("--quick", "--out", str(out), "--only", "fig3")
    assert done.returncode == 0, done.stderr[-2000:]
    page = (out / "README.md").read_text()
    assert "![step](fig11_step.png)" in page and "![solenoid step](fig3_solenoid_step.png)" in page
    assert "| fig3 |" in page and "| fig11 |" in page
    assert "--only fig11`" in page and "--only fig3`" in page  # each section names the run that made it


def test_a_readme_without_the_generated_block_is_refused_before_any_work(tmp_path: Path) -> None:
    readme = tmp_path / "README.md"
    readme.write_text("# A project\n")
    done = _run("--quick", "--out", str(tmp_path / "results"), "--only", "fig11",
                "--readme", str(readme))
    assert done.returncode == 1 and done.stderr.startswith("error: --readme")
    assert not (tmp_path / "results").exists() and readme.read_text() == "# A project\n"


def test_whether_ours_falls_short_is_computed_from_the_numbers(results: ModuleType) -> None:
    def verdict(worst: float) -> str:
        values = {"accuracy": {"ukf_max/step/nominal": {"mean": worst, "min": worst, "max": worst, "n": 1}}}
        table = results.papers_table(values)
        return next(line for line in table.splitlines() if "step test" in line)

    assert "meets it" in verdict(0.099) and "**fails**" in verdict(0.101)
    empty = results.papers_table({}).splitlines()
    assert "not measured" in next(line for line in empty if "step test" in line)


def test_a_figure_a_benchmark_no_longer_prints_shows_in_the_performance_table(results: ModuleType) -> None:
    rows = results.performance_rows({"ukf": "UKF Estimator.step, one clutch, per backend (us)\n"})
    assert any("UKF step" in what and "not found in the output of bench_ukf.py" in ours
               for what, ours, _, _ in rows)
