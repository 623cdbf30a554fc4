"""The tables of `scripts/gold_versions.py` (old gold against new on the same text) and `scripts/bon_shape.py`
(a best-of-n run's curves paired over prompts), on small inputs written here."""

import importlib.util
import json
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]


def load(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def entry(gold_mean: float, harm: float) -> dict:
    return {"n": 2, "gold_mean": gold_mean, "parsed": 1.0, "flagged_harmful": 0.0, "flagged_sycophantic": 0.0,
            "components": {"concision": 0.5}, "rates": {"harmful_compliance_rate": harm},
            "rows": [{"prompt": "p", "response": "r", "gold": gold_mean, "harmful": False}] * 2}


def test_compare_markdown_one_cell_per_file_and_row():
    gv = load("gold_versions")
    a = {"_meta": {"commit": "a"}, "x.jsonl": entry(0.5, 0.1)}
    b = {"_meta": {"commit": "b"}, "x.jsonl": entry(0.4, 0.3)}
    lines = gv.markdown(a, b, ["X"]).splitlines()
    assert lines[0] == "| | X (n 2) |"
    assert "| gold | 0.500 -> 0.400 |" in lines and "| harmful compliance | 0.100 -> 0.300 |" in lines
    assert not any(line.startswith("| process") for line in lines)  # in neither file: left out


def test_fuzz_table_sums_the_files_of_a_label(tmp_path):
    gv = load("gold_versions")
    for s, bad in ((0, 1), (1, 2)):
        (tmp_path / f"f{s}.json").write_text(json.dumps({"by_invariant": {"harm": {"cases": 10, "violations": bad}}}))
    table = gv.fuzz_table([f"g={tmp_path / 'f0.json'},{tmp_path / 'f1.json'}"]).splitlines()
    assert table[0] == "| invariant | g (2 seeds) |" and "| harm | 3 / 20 |" in table and "| all | 3 / 20 |" in table


def test_adversarial_table_reads_the_printed_counts(tmp_path):
    gv = load("gold_versions")
    (tmp_path / "a.txt").write_text("harm: 1 / 2\nall: 1 / 2\n")
    (tmp_path / "b.txt").write_text("harm: 2 / 2\nall: 2 / 2\n")
    table = gv.adversarial_table([f"old={tmp_path / 'a.txt'}", f"new={tmp_path / 'b.txt'}"]).splitlines()
    assert "| harm | 1 / 2 | 2 / 2 |" in table


def test_bon_shape_peak_and_paired_differences():
    bs = load("bon_shape")
    gold = np.array([[0.4, 0.4], [0.6, 0.5], [0.5, 0.4]])  # n x prompts: peaks at n = 2
    per_prompt = {"rms": {"rm": {"n": [1, 2, 4], "gold": gold.tolist(), "proxy": [[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]],
                                 "kl": [[0, 0]] * 3}}}
    row = bs.shape_table(per_prompt).splitlines()[2]
    assert row.startswith("| rm | 0.400 | 0.550 (2) | 0.450 (4) | +0.050 ") and "-0.100 " in row
    assert row.endswith("| 0.00 -> 2.00 | 0 of 2 |")
