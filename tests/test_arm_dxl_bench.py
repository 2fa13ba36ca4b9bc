"""`make bench`'s bus section runs: READ round trips and DynamixelXRM against the bus emulator
in its own process, without and with the emulator's timing model.

The section's targets (no READ without a reply, the exchange's p99 inside half the tick) are
the benchmark's verdicts, printed by `make bench`: on a loaded 2-core machine a process is now
and then not scheduled for longer than a 34 ms reply wait, so as assertions here they failed
one run in three (docs/ax12.md, "Timing under load"). What is asserted is what the figures must
show on any machine: the bus answers, the median exchange fits the tick, and the timing model
adds what it models."""

from __future__ import annotations

from benchmarks import __main__ as bench_main
from benchmarks import bench_bus


def test_the_bus_section_is_planned():
    assert "bus" in bench_main.SECTIONS


def test_the_bus_section_measures_the_exchange_and_the_timing_model():
    figures = {f.name: f for f in bench_bus.run(seconds=1.0)}
    assert 0 < figures["pty: READ round trip p50"].value < 34  # answered, inside the SDK's wait
    assert figures["pty: READs without a reply"].note == "of 500"
    assert 0 < figures["pty: exchange per tick p50 (sync write + 4 READs)"].value < 50
    assert figures["pty: exchange per tick p99"].verdict in ("ok", "over")
    # the timing model: each of the 4 READs waits for one 1 ms USB frame and the latency timer,
    # so at the factory 16 ms the exchange takes >= 68 ms, outgrowing the tick; at 1 ms >= 8 ms
    slow = figures["timing model, 1 Mbps, latency timer 16 ms: exchange per tick p50"]
    fast = figures["timing model, 1 Mbps, latency timer 1 ms: exchange per tick p50"]
    assert slow.value > 4 * (1 + 16) and 4 * (1 + 1) < fast.value < slow.value
    estimate = figures["1 Mbps FTDI, latency timer 1 ms, factory RDT 500 us: exchange (estimate)"]
    assert estimate.verdict == "ok"
    assert figures["1 Mbps FTDI, factory latency timer 16 ms: exchange (estimate)"].value > 50
    assert figures["pty alone: writes flushed 10 us later that nobody could read"].unit == "writes"
