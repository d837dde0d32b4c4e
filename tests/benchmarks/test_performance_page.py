"""docs/performance.md is what benchmarks/performance_page.py writes from the committed results."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_the_performance_page_is_up_to_date():
    res = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "performance_page.py"), "--check"], capture_output=True, text=True
    )
    assert res.returncode == 0, res.stderr
