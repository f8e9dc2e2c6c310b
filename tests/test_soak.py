"""`uvmsd bench soak`, shortened: the daemon on the HIL loopback for 15 s with telemetry and
recording (timing goals are not asserted: the machine is shared)."""

from __future__ import annotations

import numpy as np

from uvmsd.bench import soak


def test_soak_config_patches_ports_and_telemetry() -> None:
    text = soak.HIL_CONFIG.read_text()
    out = soak.soak_config_text(text, 40001, 40002, 40003)
    assert 'url: "udpin:127.0.0.1:40001"' in out
    assert "port: 40002" in out and "port: 29536" not in out
    assert ("telemetry: {enabled: true, zenoh: {listen: [tcp/127.0.0.1:40003], "
            "multicast_scouting: false}}\n") in out
    assert out.count("telemetry:") == text.count("telemetry:")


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
    assert r["ticks"] > 0.5 * 15 * 500, r
    assert r["mcap_files"] >= 1 and r["mcap_gap_free"], r
    assert r["mcap_state_messages"] > 1000, r
    assert r["rss_samples"] > 5, r
    assert r["rss_start_mb"] is not None and r["rss_growth_mb"] is not None, r
