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
