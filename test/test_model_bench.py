"""The shape of the model cases of `softarm bench --json` (not timed: speed is measured by the bench itself)."""

from __future__ import annotations

import json

from softarm_ros.bench import solver as bench


def test_scaling_case_reports_every_n_and_the_memory():
    out = bench.bench_scaling(duration=0.01)
    json.dumps(out)
    assert out["n_nodes"] == [10, 20, 40, 80, 160]
    assert len(out["step_median_s"]) == 5 and all(t > 0 for t in out["step_median_s"])
    assert len(out["step_median_per_node_s"]) == 5
    assert 0 < out["rss_mb"] and out["target_rss_mb"] == 300.0


def test_arm_and_cantilever_cases_carry_their_targets():
    arm = bench.bench_arm(repeat=1, duration=0.02)
    assert arm["target_real_time_factor"] == 100.0 and arm["real_time_factor"] > 0 and arm["step_median_s"] > 0
    cant = bench.bench_cantilever(repeat=1, duration=0.02)
    json.dumps(cant)
    assert cant["target_real_time_factor"] == 65.0 and cant["real_time_factor"] > 0
    assert cant["lambda_L"] > 8.0  # the bending family at dt = 2 ms (9.0)
    eq = cant["equal_accuracy"]
    # the engine's static tip at N = 40 within 0.02 mm of the converged one; the peer's first-order scheme
    # needs N = 40 * 0.6145 mm / error nodes to match it
    assert eq["engine_static_tip_error_m"] < 2e-5 and eq["peer_n_nodes_needed"] > 40 * 30
    assert cant["dt_1ms"]["target_real_time_factor"] == 10.0 and cant["dt_1ms"]["lambda_L"] > 12.0
    assert cant["at_peer_tolerance"]["real_time_factor"] > 0 and "1e-06" in cant["at_peer_tolerance"]["case"]
