"""`uvmsd bench soak`, shortened: the daemon on the HIL loopback for 15 s with telemetry and
recording (timing goals are not asserted: the machine is shared)."""

from __future__ import annotations

import numpy as np

from uvmsd.bench import soak
from uvmsd.config import load_config


def test_soak_config_lays_ports_and_telemetry_over_the_hil_config(tmp_path) -> None:
    out = soak.write_soak_config(soak.HIL_CONFIG, tmp_path / "soak.yaml", 40001, 40002, 40003,
                                 joint_timeout_ticks=7)
    cfg, base = load_config(out), load_config(soak.HIL_CONFIG)
    assert cfg.backend.mavlink.url == "udpin:127.0.0.1:40001"
    assert [b.port for b in cfg.backend.can.buses] == [40002] * len(base.backend.can.buses)
    assert cfg.telemetry.zenoh.listen == ("tcp/127.0.0.1:40003",)
    assert not cfg.telemetry.zenoh.multicast_scouting and not cfg.telemetry.commands.enabled
    assert cfg.loop.watchdog.joint_timeout_ticks == 7
    assert cfg.loop.watchdog.inputs_timeout_s == soak.SIM_READY_S  # the sim-server starts after
    assert cfg.backend.kind == base.backend.kind == "hardware"
    assert len(cfg.manipulator.links) == len(base.manipulator.links)


def test_rss_growth_windows() -> None:
    t = np.arange(0.0, 600.0)
    kb = 1024.0 * (100.0 + t / 100.0)  # +1 MB per 100 s
    g = soak.rss_growth(t, kb, 600.0)  # first/last minute after 10 s: 40 s to 570 s apart
    assert abs(g["rss_growth_mb"] - 5.3) < 0.05
    t = np.arange(0.0, 15.0)
    g = soak.rss_growth(t, 1024.0 * (100.0 + t), 15.0)  # 4..14 s: 2 samples each end
    assert g["rss_start_mb"] == 104.5 and g["rss_end_mb"] == 113.5


def test_short_soak_runs_clean_and_records_gap_free() -> None:
    r = soak.run(minutes=0.25)
    assert r["daemon_exit_code"] == 0, r
    assert r["faults"] == 0 and r["controller_faults"] == 0 and r["goals"]["no_fault"], r
    # the loop ran the whole 15 s: every deadline ticked or, on a loaded machine, skipped
    assert r["ticks"] + r["skipped"] >= 0.95 * 15 * 500, r
    assert r["mcap_files"] >= 1 and r["mcap_gap_free"], r
    assert r["mcap_state_messages"] > 1000, r
    assert r["rss_samples"] > 5, r
    assert r["rss_start_mb"] is not None and r["rss_growth_mb"] is not None, r
