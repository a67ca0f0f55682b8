"""``benchmarks/results.py`` at its tiny setting: every product is made and linked (nothing is timed)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_the_results_command_makes_every_product_at_its_quick_setting(tmp_path: Path) -> None:
    out = tmp_path / "results"
    done = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "results.py"), "--quick", "--out", str(out),
         "--jobs", "2"],
        capture_output=True, text=True, check=False, timeout=1200,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    page = (out / "README.md").read_text()
    assert page.startswith("# Results\n") and "Made by `python benchmarks/results.py --quick" in page
    linked = [line.split("](", 1)[1].rstrip(")") for line in page.splitlines() if line.startswith("![")]
    assert len(linked) >= 8
    for name in linked:
        assert (out / name).read_bytes()[:8] == PNG_MAGIC, name
    rows = json.loads((out / "accuracy.json").read_text())
    assert rows and {r["estimator"] for r in rows} >= {"ukf", "model", "valve"}
    assert all(math.isfinite(r["rms"]) and 0.0 <= r["within_2std"] <= 1.0 for r in rows if r["ticks"])
    # Each benchmark ran to its end: none of their sections reports an exit status.
    performance = page.split("### Performance", 1)[1]
    assert performance.count("#### ") == 5 and "(exit " not in performance
