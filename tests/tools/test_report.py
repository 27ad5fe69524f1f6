"""tools/report.py: a large fleet's link table shows its worst links and sums up the rest."""

from fleetform.tools.report import rest_summary, worst_links


def link(j, i, loss=0.0, unused=0, p99=10.0):
    return {"link": f"{j}->{i}", "ticks": 1000, "used": 1000 - unused, "unused": unused,
            "lost": int(loss * 1000), "loss_rate": loss, "age_p50_ms": 10.0, "age_p99_ms": p99}


def test_a_small_fleet_shows_every_link():
    links = [link(1, 0), link(0, 1)]
    assert worst_links(links) == (links, [])


def test_the_worst_links_of_a_large_fleet_in_table_order_and_a_line_for_the_rest():
    links = [link(j, i) for i in range(50) for j in ((i + 1) % 50, (i - 1) % 50)]
    links[70] = link(34, 35, loss=0.3)
    links[5] = link(3, 2, unused=40)
    links[90] = link(44, 45, p99=None)  # never used
    links[11] = link(6, 5, p99=25.0)
    shown, rest = worst_links(links, k=4)
    assert [r["link"] for r in shown] == ["3->2", "6->5", "34->35", "44->45"]
    assert len(rest) == 96
    assert rest_summary(rest) == ("the other 96 links: loss at most 0.0 %, age p99 at most "
                                  "10.0 ms (--all-links lists them)")


def test_the_phase_table_is_not_squeezed_on_a_pipe(capsys):
    """On a pipe rich assumes 80 columns, and the phase table's headers read "settl…":
    ``fleet report`` / ``fleet up`` / ``fleet sweep`` print it at TABLE_WIDTH at least."""
    from fleetform.tools.analysis import TABLE_WIDTH, phase_rows, phase_table, table_console
    from tests.tools.test_analysis import synthetic_run

    console = table_console()
    assert not console.is_terminal and console.width >= TABLE_WIDTH
    console.print(phase_table(phase_rows(synthetic_run(), names=["closing"])[3], "run"))
    out = capsys.readouterr().out
    assert "steady RMS" in out and "…" not in out
