"""fleet sweep over real fleets: a 2 x 2 grid writes the table and the figure, and the same
sweep twice writes the same table (lockstep is deterministic)."""

import csv
import json
import subprocess

import pytest

from tests.conftest import FLEET

pytestmark = pytest.mark.integration


def sweep(out):
    p = subprocess.run([*FLEET, "sweep", "--delay", "0,100", "--loss", "0,0.3", "--duration",
                        "4", "-o", str(out), "-q"], capture_output=True, text=True,
                       timeout=600, stdin=subprocess.DEVNULL)
    assert p.returncode == 0, p.stderr[-3000:]
    return p.stdout


def test_a_small_sweep_writes_its_table_and_figure_the_same_twice(tmp_path):
    first = sweep(tmp_path / "a")
    sweep(tmp_path / "b")
    a, b = tmp_path / "a", tmp_path / "b"
    assert (a / "sweep.csv").read_text() == (b / "sweep.csv").read_text()
    assert (a / "sweep.json").read_text() == (b / "sweep.json").read_text()
    assert (a / "sweep.png").read_bytes()[:4] == b"\x89PNG"
    rows = list(csv.DictReader(open(a / "sweep.csv")))
    assert {(r["delay_ms"], r["loss"]) for r in rows} == {
        ("0.0", "0.0"), ("0.0", "0.3"), ("100.0", "0.0"), ("100.0", "0.3")}
    meta = json.loads((a / "sweep.json").read_text())
    assert meta["delay_ms"] == [0.0, 100.0] and len(meta["rows"]) == len(rows) == 4
    # the faults change the run: delay and loss give other numbers than the clean link
    clean, bad = (next(r for r in rows if (r["delay_ms"], r["loss"]) == k)
                  for k in (("0.0", "0.0"), ("100.0", "0.3")))
    assert clean["steady_rms_cm"] != bad["steady_rms_cm"]
    assert "steady window RMS" in first and not (a / "runs").exists()
