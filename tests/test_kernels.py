"""The compiled kernels (numba) of the onboard loop: compiled at construction, never inside it."""

from __future__ import annotations

import subprocess
import sys

import pytest

CHECK = r"""
import json
from sim.sil import run_mission
from ugv_stack.commands.demo import DEMO_START, load_demo_goals
from ugv_stack.field import DEMO_FIELD, load_field
from ugv_stack import planning
from ugv_stack.perception import ekf, localise, scan, tracker
from ugv_stack.policy.onnx_runner import DEFAULT_MODEL, OnnxPolicy
from ugv_stack.runtime import Runtime
from ugv_stack.safety import geometry, supervisor, walkways

kernels = {
    "match": localise._match_sums,
    "mask": tracker._mask_kernel,
    "world": tracker._world_kernel,
    "cluster": tracker._cluster_kernel,
    "clean": scan._clean_kernel,
    "sectors": scan._sector_kernel,
    "points": scan._points_kernel,
    "frame": supervisor._to_current_frame,
    "distance": geometry._distance_kernel,
    "gaps": geometry._gaps_kernel,
    "sweep": geometry._sweep_kernel,
    "ladder": geometry._ladder_kernel,
    "arc": geometry._arc_poses_kernel,
    "arc_points": geometry._arc_points_kernel,
    "predict": supervisor._predict_kernel,
    "follow": walkways._follow_kernel,
    "motion": ekf._motion,
    "scalar_update": ekf._scalar_update,
    "unwrapped": ekf._unwrapped,
    "gate": ekf._gate_and_symmetrise,
    "line_clear": planning._line_clear_kernel,
    "lookahead": planning._lookahead_kernel,
}
fm = load_field(DEMO_FIELD)
policy = OnnxPolicy(DEFAULT_MODEL)
Runtime(policy, fm)  # construction warms every kernel up
before = {k: len(f.signatures) for k, f in kernels.items()}
res = run_mission(fm, load_demo_goals(fm)[:1], policy, start=DEMO_START, seed=0)
after = {k: len(f.signatures) for k, f in kernels.items()}
print(json.dumps({"before": before, "after": after, "ticks": res.ticks}))
"""


@pytest.mark.slow
def test_no_kernel_compiles_inside_the_control_loop():
    """In a fresh process: a runtime's construction compiles (or loads) each kernel for the
    argument types the loop gives it, and a mission on the demo field, with people, adds none
    (a compilation inside the loop would cost a tick 0.1-2 s)."""
    out = subprocess.run([sys.executable, "-c", CHECK], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    import json

    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["ticks"] > 100
    assert all(n >= 1 for n in got["before"].values()), got
    assert got["after"] == got["before"], got


def test_people_prediction_equals_the_numpy_form():
    """The supervisor's constant-velocity prediction of people against its numpy form."""
    import numpy as np

    from ugv_stack.safety.supervisor import _predict_kernel

    rng = np.random.default_rng(6)
    for _ in range(20):
        n = int(rng.integers(1, 6))
        p, vel = rng.uniform(-5, 5, (n, 2)), rng.uniform(-1.5, 1.5, (n, 2))
        A = rng.normal(0, 0.3, (n, 4, 4))
        P = A @ A.transpose(0, 2, 1)
        P[0, 0, 0] = np.inf if rng.random() < 0.3 else P[0, 0, 0]
        lag, t = rng.uniform(0, 0.3, n), 0.1 * np.arange(0, 61)
        q, reach = _predict_kernel(p, vel, P, lag, t, 1.0, 0.25, 1.0, 0.3, 0.11)
        dt = t[None, :] + lag[:, None]
        want_q = p[:, None, :] + dt[..., None] * vel[:, None, :]
        pp, pv = P[:, 0, 0] + P[:, 1, 1], P[:, 0, 2] + P[:, 1, 3]
        vv = P[:, 2, 2] + P[:, 3, 3]
        var = pp[:, None] + 2 * dt * pv[:, None] + dt**2 * vv[:, None] + dt**4 / 2
        var = np.where(np.isfinite(var), np.maximum(var, 0.0), np.inf)
        want_r = 0.25 + np.minimum(np.sqrt(var), 0.3) + 0.11
        np.testing.assert_allclose(q, want_q, rtol=0, atol=1e-12)
        np.testing.assert_allclose(reach, want_r, rtol=0, atol=1e-12)
