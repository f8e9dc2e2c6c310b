"""Fault injection against the HIL loopback (issue 7): every run of :mod:`uvmsd.bench.faults`
(the daemon and the sim-server as subprocesses, the CAN hub and a MAVLink proxy switching
faults while they run, shore commands over zenoh), each phase checked against its expected
behaviour, each run against the invariants (exit 0, no exception from the loop, no torque
beyond limits in the record or at the nodes, the record whole)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.support import HIL_TEST_CONFIG
from uvmsd.bench import faults


@pytest.mark.parametrize("which", list(faults.RUNS))
def test_faults_behave_as_expected(which: str, tmp_path: Path) -> None:
    if which == "tlog" and not faults.tlog_path().exists():
        pytest.skip(f"the ArduSub logs are not beside the checkout ({faults.tlog_path()})")
    r = faults.run(which, HIL_TEST_CONFIG, workdir=tmp_path)  # kept by pytest for a failure
    problems = r["problems"] + [f"{x['phase'].name}: {p}" for x in r["rows"]
                                for p in x["problems"]]
    assert not problems, faults.table([r])
