"""The machine reference timed next to benchmarks: positive, and it measures work (a slower
workload takes longer), so two benchmark figures can be compared through it."""

from ugv_stack.commands import machine


def test_reference_is_positive_and_tracks_more_work(monkeypatch):
    # Four times the loop's work must read as clearly slower (the median of 5 runs keeps a
    # noisy machine's spikes out): the figure measures work, not a constant.
    fast = machine.reference_ms(repeats=5)
    assert fast["python_loop_ms"] > 0 and fast["numpy_5x5_ms"] > 0
    monkeypatch.setattr(machine, "_LOOP_N", machine._LOOP_N * 4)
    slow = machine.reference_ms(repeats=5)
    assert slow["python_loop_ms"] > 2.0 * fast["python_loop_ms"], (fast, slow)


def test_reference_line_shows_both_readings():
    ref = {
        "before": {"python_loop_ms": 12.5, "numpy_5x5_ms": 4.2},
        "after": {"python_loop_ms": 13.0, "numpy_5x5_ms": 4.4},
    }
    line = machine.reference_line(ref)
    assert "12.5 -> 13.0 ms" in line and "4.2 -> 4.4 ms" in line and "\n" not in line
