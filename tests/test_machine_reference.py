"""The machine reference timed next to benchmarks: positive, and it measures work (a slower
workload takes longer), so two benchmark figures can be compared through it."""

from ugv_stack.commands import machine


def test_reference_is_positive_and_tracks_a_slower_machine(monkeypatch):
    fast = machine.reference_ms(repeats=3)
    assert fast["python_loop_ms"] > 0 and fast["numpy_5x5_ms"] > 0
    real_loop = machine._python_loop
    monkeypatch.setattr(machine, "_python_loop", lambda: real_loop() + 0.05)  # 50 ms slower
    slow = machine.reference_ms(repeats=3)
    assert slow["python_loop_ms"] >= 50.0


def test_reference_line_shows_both_readings():
    ref = {
        "before": {"python_loop_ms": 12.5, "numpy_5x5_ms": 4.2},
        "after": {"python_loop_ms": 13.0, "numpy_5x5_ms": 4.4},
    }
    line = machine.reference_line(ref)
    assert "12.5 -> 13.0 ms" in line and "4.2 -> 4.4 ms" in line and "\n" not in line
