"""Kill anywhere, lose nothing (slow): `scripts/kill_harness.py` kills the smoke chain once inside every stage,
reruns it, and requires the uninterrupted run's summary.json and no stage that looks finished but is not."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_killed_anywhere_the_smoke_chain_recovers(tmp_path):
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "kill_harness.py"), "--out", str(tmp_path),
                           "--kills", "1", "--threads", "1"], cwd=ROOT, capture_output=True, text=True, timeout=3600)
    report = json.loads((tmp_path / "kill_harness.json").read_text())
    assert proc.returncode == 0 and report["all_recovered"], proc.stdout[-2000:]
    assert {t["stage"] for t in report["trials"]} == {"world", "pretrain", "sft", "prefs", "rm", "bon", "ppo", "dpo"}
