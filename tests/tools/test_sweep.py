"""fleet sweep's pure parts: the grid, its value types, the table rows, the figure."""

import argparse

import pytest

from fleetform.tools import sweep
from fleetform.tools.cli import main


def test_the_grid_is_every_delay_loss_and_seed_in_order():
    cells = sweep.grid([0.0, 50.0], [0.0, 0.3], 2)
    assert len(cells) == 8 and cells[0] == sweep.Cell(0.0, 0.0, 0)
    assert cells[-1] == sweep.Cell(50.0, 0.3, 1) and cells[-1].name == "d50_l0.3_s1"


def test_lists_are_parsed_sorted_and_bad_ones_are_one_line():
    assert sweep._floats("100,0,50,50") == [0.0, 50.0, 100.0]
    for bad in ("", "a,b", "-5"):
        with pytest.raises(argparse.ArgumentTypeError):
            sweep._floats(bad)
    with pytest.raises(argparse.ArgumentTypeError, match="probability"):
        sweep._losses("0,1.5")


def test_rows_are_in_cm_and_keep_missing_values_missing():
    ph = {"phase": "hline", "steady_rms": 0.0123456, "steady_max": 0.02,
          "steady_pairwise_max": 0.03, "end_error": None, "settle_1cm": 2.345,
          "max_tilt_deg": 33.333, "leader_rms": 0.001}
    (row,) = sweep.table_rows(sweep.Cell(100.0, 0.3, 2), [ph])
    assert list(row) == sweep.COLUMNS
    assert row["steady_rms_cm"] == 1.2346 and row["end_error_cm"] is None
    assert row["settle_1cm_s"] == 2.35 and row["seed"] == 2


def test_the_figure_has_a_panel_per_phase(tmp_path):
    rows = [{"delay_ms": d, "loss": p, "seed": s, "phase": ph, "steady_rms_cm": 0.1 + d / 100}
            for d in (0.0, 100.0) for p in (0.0, 0.3) for s in (0, 1) for ph in ("a", "b")]
    out = tmp_path / "f.png"
    sweep.write_figure(out, rows, "x")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("argv, words", [
    (["--seeds", "0"], "--seeds must be >= 1"),
    (["--controller", "nope"], "MODULE:CLASS"),
    (["--scenario", "nosuch"], "nosuch"),
])
def test_bad_arguments_are_one_line_errors(argv, words, capsys, tmp_path):
    assert main(["sweep", "-o", str(tmp_path / "o"), *argv]) == 2
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err
