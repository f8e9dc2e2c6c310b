"""`uvmsd bench tick --json`: one object with the contract's fields (docs/cli.md)."""

from __future__ import annotations

import json

from uvmsd.cli import main


def test_bench_tick_json_has_the_contract_fields(capsys):
    assert main(["bench", "tick", "--json", "--seconds", "0.5", "--paced-seconds", "0.4"]) == 0
    result = json.loads(capsys.readouterr().out)
    for key in ("tick_median_us", "tick_p99_us", "plant_step_median_us", "tick_cpu_median_us",
                "daemon_tick_median_us", "sim_read_median_us"):
        assert result[key] > 0, key
    assert result["tick_p99_us"] >= result["tick_median_us"]
    assert result["daemon_tick_p99_us"] >= result["daemon_tick_median_us"]
    assert result["controller"] == "two_time_scale" and result["task"] == "pose"
    assert result["sim_read_p99_us"] >= result["sim_read_median_us"]
    assert result["ticks"] > 0 and result["plant_steps"] == 2 * result["ticks"]  # 1 kHz, 500 Hz
    assert result["faults"] == 0
    # the same loop paced by the daemon's clock: 200 ticks at 500 Hz, the first 20 not counted
    assert result["paced_ticks"] == 180
    assert result["paced_tick_p99_us"] >= result["paced_tick_median_us"] > 0
    assert result["paced_sim_read_p99_us"] >= result["paced_sim_read_median_us"] > 0
    assert result["paced_over_back_to_back"] == round(
        result["paced_tick_median_us"] / result["tick_median_us"], 2)
