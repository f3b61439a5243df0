"""docs/results.md and docs/fault_campaign.md show exactly what their generated data says.

``benchmarks/make_results.py --check`` renders every table from ``docs/generated/`` and fails
when a committed table differs, so a hand-edited number (or data re-run without re-rendering)
breaks the suite.
"""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_every_table_matches_its_generated_data():
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "make_results.py"),
                           "--check"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_no_table_is_left_ungenerated():
    for doc in ("results.md", "fault_campaign.md"):
        lines = (ROOT / "docs" / doc).read_text().splitlines()
        assert not any(line.startswith("(not generated") for line in lines), doc
        opened = [x for x in lines if x.startswith("<!-- table:") and x.endswith(" -->")]
        closed = [x for x in lines if x.startswith("<!-- /table:") and x.endswith(" -->")]
        assert opened and len(opened) == len(closed), doc
