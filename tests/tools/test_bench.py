"""fleet bench's report: what it prints from a run's figures (the figures themselves are
measured, never asserted: they belong to the machine)."""

import pytest

from fleetform.tools import bench
from fleetform.tools.recorder import RecorderStats, behind_warning, last_line


def _latency() -> dict:
    return {"latency_p50_ms": 1.8, "latency_p99_ms": 4.0, "echo_p50_ms": 1.2,
            "echo_p99_ms": 2.0, "rss_mb": [30.0, 31.0, 29.0], "wakeup_cpu_us": 65.0}


def test_report_names_the_machine_speed_of_its_run():
    text = bench.render({"probe": [0.25, 0.31], "latency": _latency()}, 20.0)
    assert "read 0.25 s / 0.31 s" in text
    assert "| CPU of one wake-up" in text and "65 us per sample" in text
    assert "| latency / echo at p50 | 1.50 | <= 1.5 | met |" in text


def test_kept_figures_keep_their_probe_and_the_new_parts_say_theirs():
    text = bench.render({"probe": [0.25, 0.31], "probe_only": [0.4, 0.42]}, 20.0)
    assert "0.25 s / 0.31 s, no wake-up probe (the parts re-measured with --only: 0.40 s / " \
           "0.42 s)" in text
    assert "(not measured)" in bench.render({}, 20.0)


def test_each_part_measured_again_keeps_its_own_date_and_probe(tmp_path, monkeypatch):
    """Two --only runs after a full one: the header names the full run's probe and each
    re-measured part's date and probe, not only the last run's."""
    out = tmp_path / "B.md"
    probes = iter([0.2, 0.21, 0.14, 0.15, 0.3, 0.31])
    monkeypatch.setattr(bench, "speed_probe_s", lambda *a: next(probes))
    wakes = iter([50.0, 52.0, 60.0, 61.0, 70.0, 71.0])
    monkeypatch.setattr(bench, "wakeup_probe_us", lambda *a: next(wakes))
    monkeypatch.setattr(bench, "control_step_us", lambda: (10.0, 20.0))
    monkeypatch.setattr(bench, "memory_per_hosted_agent", lambda *a: {
        "one_mb": 30.0, "k": 50, "k_mb": 31.0, "per_agent_mb": 0.02})
    monkeypatch.setattr(bench, "PARTS", ["step", "memory"])  # a full run of these two
    parser = bench.argparse.ArgumentParser()
    sub = parser.add_subparsers()
    bench.add_parser(sub)
    for only in (["step", "memory"], ["step"], ["memory"]):
        args = parser.parse_args(["bench", "-o", str(out), "--only", *only])
        if only == ["step", "memory"]:
            args.only = None  # the full run
        assert bench.run_bench(args) == 0
    text = out.read_text()
    assert "read 0.20 s / 0.21 s, wake-up 50 / 52 us; measured again since, with " \
           "`--only`: " in text
    assert "memory on " in text and "(0.30 s / 0.31 s, wake-up 70 / 71 us)" in text
    assert "step on " in text and "(0.14 s / 0.15 s, wake-up 60 / 61 us)" in text


def test_wakeup_probe_measures_a_round_trip():
    us = bench.wakeup_probe_us(rounds=20, gap_s=0.0005)
    assert 1.0 < us < 100_000.0  # a real round trip through a second process


def test_the_echo_on_the_fleet_runtimes_is_shown_beside_the_plain_one():
    lat = {**_latency(), "echo_fleet_p50_ms": 0.9, "echo_fleet_p99_ms": 1.5}
    text = bench.render({"latency": lat}, 20.0)
    assert "| latency / echo at p50 | 1.50 | <= 1.5 | met |" in text  # the plain echo's
    assert "on the fleet's Zenoh runtimes, same run, p50 / p99; latency / it | " \
           "0.900 / 1.500 ms; 2.00 |" in text
    assert "on the fleet's Zenoh runtimes" not in bench.render({"latency": _latency()}, 20.0)


def test_the_floor_on_the_fleet_runtimes_is_shown_beside_the_plain_one():
    ls = {"3": {"rtf": 24.0, "processes": 1}}
    text = bench.render({"lockstep": ls, "floor": {"3": 20.0},
                         "floor_fleet_rt": {"3": 30.0}}, 20.0)
    assert "fleetform / floor | 20.0x; 1.20 | >= 0.75 | met |" in text
    assert "on the fleet's Zenoh runtimes, placed by the OS; fleetform / it | 30.0x; 0.80 |" \
        in text


def test_an_old_run_without_the_wake_up_figure_still_renders():
    lat = _latency()
    del lat["wakeup_cpu_us"]
    assert "| CPU of one wake-up" not in bench.render({"latency": lat}, 20.0)


def test_speed_probe_measures_something():
    assert 0.0 < bench.speed_probe_s(20_000) < 5.0


def test_a_repeated_figure_is_the_median_run_and_shows_its_range():
    runs = iter([{"rtf": 18.0, "n": 1}, {"rtf": 15.2, "n": 2}, {"rtf": 21.5, "n": 3}])
    r = bench.median_run(3, lambda: next(runs))
    assert r["n"] == 1 and r["rtf_runs"] == [15.2, 18.0, 21.5]
    ls = {**r, "processes": 1}
    text = bench.render({"lockstep": {"3": ls}}, 20.0)
    assert "| 18.0x real time (median of 3: 15.2-21.5x) | >= 20x | **not met** |" in text
    one = bench.median_run(1, lambda: {"rtf": 8.5, "processes": 1})
    assert "| 8.50x real time | >= 8x | met |" in bench.render({"lockstep": {"10": one}}, 20.0)
    # near the 1x target two decimals: "1.0x ... not met" was 0.954x
    near = {"rtf": 0.954, "processes": 2}
    assert "| 0.95x real time | >= 1x | **not met** |" in \
        bench.render({"lockstep": {"100": near}}, 20.0)


def test_paired_rounds_report_their_median_ratio_and_range():
    pairs = [(0.9, 0.5), (0.6, 0.4), (1.2, 0.5), (0.8, 0.5)]  # ratios 1.8, 1.5, 2.4, 1.6
    assert bench.paired_ratio(pairs) == pytest.approx((1.7, 1.5, 2.4))
    text = bench.render({"latency": {**_latency(), "paired": pairs}}, 20.0)
    assert "| the same in 4 paired rounds (the fleet alone 4 s, then the echo 3 s): median " \
           "(lowest-highest) | 1.70 (1.50-2.40) |  |  |" in text
    assert "paired rounds (the fleet" not in bench.render({"latency": _latency()}, 20.0)


def test_the_latency_target_is_marked_on_the_flight_of_median_ratio_with_the_range():
    def flight(fleet, echo):
        return {**_latency(), "latency_p50_ms": fleet, "echo_p50_ms": echo,
                "echo_ratio": fleet / echo}
    flights = iter([flight(0.30, 0.19), flight(0.45, 0.47), flight(0.29, 0.20)])
    lt = bench.median_run(3, lambda: next(flights), key="echo_ratio")
    assert lt["latency_p50_ms"] == 0.29  # one flight's figures, not a mix
    text = bench.render({"latency": lt}, 20.0)
    assert "| latency / echo at p50 | 1.45 (median of 3: 0.96-1.58) | <= 1.5 | met |" in text
    # a report of one flight (before flights were repeated, or --quick) shows no range
    assert "| latency / echo at p50 | 1.50 | <= 1.5 | met |" in \
        bench.render({"latency": _latency()}, 20.0)


def test_the_security_rows_are_the_pair_of_median_realtime_ratio_with_every_pairs_range(
        monkeypatch, tmp_path):
    flights = iter([  # (lockstep rtf, realtime p50) per flight: plain, then secured
        (50.0, 0.20), (45.0, 0.25),  # ratios 1.25 realtime, 1.11 lockstep
        (50.0, 0.30), (40.0, 0.30),  # 1.00, 1.25
        (50.0, 0.20), (50.0, 0.28)])  # 1.40, 1.00
    state = {}

    def fly(port, n, scenario, clock, *a, **k):
        if clock == "lockstep":
            state["ls"], state["rt"] = next(flights)
            return {"rtf": state["ls"]}
        return {"latency_p50_ms": state["rt"], "latency_p99_ms": 1.0}
    monkeypatch.setattr(bench, "fly", fly)
    monkeypatch.setattr("fleetform.tools.secure.init", lambda *a: None)
    sec = bench.security_cost(1, 20.0, tmp_path, rounds=3)
    assert sec["rt_ratio"] == pytest.approx(1.25)  # the median pair's figures, not a mix
    assert (sec["plain"]["lockstep_rtf"], sec["secure"]["lockstep_rtf"]) == (50.0, 45.0)
    text = bench.render({"secure": sec}, 20.0)
    assert "50.0x / 45.0x real time: 1.11 slower (3 pairs: 1.00-1.25) | <= 1.3 | met" \
        in text
    assert "0.200 / 0.250 ms: 1.25 (median of 3: 1.00-1.40) | <= 1.3 | met" in text


def test_realtime_n100_is_the_run_of_median_reaction_lossless_only_if_every_run_was():
    def run(p50, lossless, late):
        return {"latency_p50_ms": p50, "latency_p99_ms": 5.0, "late_pct": late,
                "lossless": lossless, "processes": 2, "cpu_per_agent_pct": 0.5,
                "rss_per_agent_mb": 1.2}
    runs = iter([run(2.4, True, 0.2), run(1.9, False, 0.1), run(2.1, True, 0.05)])
    r = bench.median_run(3, lambda: next(runs), key="latency_p50_ms")
    assert (r["latency_p50_ms"], r["late_pct"]) == (2.1, 0.05)  # one run's figures
    assert r["latency_p50_ms_runs"] == [1.9, 2.1, 2.4] and r["lossless"] is False
    text = bench.render({"realtime": {"100": r}}, 20.0)
    assert "| 2.10 / 5.00 ms (median of 3 runs, p50: 1.90-2.40 ms) | <= 2 / <= 10 ms | " \
           "**not met** |" in text
    assert "| realtime N=100: recording lossless on every key | no | yes | **not met** |" \
        in text


def test_the_recorder_lag_is_read_from_its_last_line_and_shown_when_known(tmp_path):
    log = tmp_path / "recorder.log"
    st = RecorderStats(messages=240000, max_behind_ns=3_300_000_000)
    log.write_text(f"{behind_warning(RecorderStats(max_behind_ns=2_400_000_000))}\n"
                   f"{last_line(st, 'x.mcap')}\n")  # as the recorder writes them
    assert bench.recorder_behind_s(log) == 3.3
    assert bench.recorder_behind_s(tmp_path / "none.log") is None  # killed: no last line
    log.write_text("recording to x.mcap\n")
    assert bench.recorder_behind_s(log) is None
    r = {"latency_p50_ms": 2.0, "latency_p99_ms": 5.0, "late_pct": 0.2, "lossless": True,
         "processes": 2, "cpu_per_agent_pct": 0.5, "rss_per_agent_mb": 1.2,
         "recorder_behind_s": 3.3}
    assert "| realtime N=100: the recorder at most behind the fleet | 3.3 s |  |  |" in \
        bench.render({"realtime": {"100": r}}, 20.0)
    del r["recorder_behind_s"]  # an older run's figures render without the row
    assert "the recorder at most behind" not in bench.render({"realtime": {"100": r}}, 20.0)


def test_the_dashboard_at_100_agents_has_its_own_row():
    ten = {"views": 6.4, "1fps": 1.1, "full": 5.9}
    text = bench.render({"dash": ten, "dash100": {"views": 12.3}}, 20.0)
    assert "| fleet dash CPU, 100 agents (realtime ring), 10 refreshes/s | 12.3 % of a core |" \
        in text
    assert "100 agents" not in bench.render({"dash": ten}, 20.0)


def test_the_foxglove_bridge_at_100_agents_has_its_rows():
    ten = {"watched": 3.8, "idle": 0.7, "messages_per_s": 120.0}
    hundred = {"watched": 9.4, "idle": 2.3, "messages_per_s": 120.0}
    text = bench.render({"foxglove": ten, "foxglove100": hundred}, 20.0)
    assert "| fleet foxglove CPU, 100 agents (realtime ring), the same client | 9.4 % of a " \
        "core (120 msg/s to it) |" in text
    assert "| fleet foxglove CPU, 100 agents, no client | 2.3 % of a core |" in text
    assert "100 agents" not in bench.render({"foxglove": ten}, 20.0)
