# The HIL loopback of the tests: config/odin-hil.yaml with the fast loop at 250 Hz.
#
# On the 2-core CI machine the daemon shares the cores with the simulated hardware (the plant
# and the MIT nodes, the CAN hub, the telemetry publisher: ~1.3 cores of Python at 500 Hz), so
# at 500 Hz a busy neighbour leaves the nodes' replies unread for several ticks and the runs
# degrade unpredictably. At 250 Hz the rig takes about half of that while every path (drivers,
# protocols, modes, watchdogs, faults) is the same; lock-step `reach` tracks 4.17 mm RMS at
# 250 Hz against 4.12 mm at 500 Hz. `uvmsd bench hil` measures the product's 500 Hz.
# The joint watchdog counts ticks: 125 keeps its 0.5 s (at 250 ticks, 1 s of a silent node's
# stale state let the tool controller saturate the others as the limp joint fell: one
# full-suite `test_faults[can]`, 2026-12-20).
extends: ../config/odin-hil.yaml

loop:
  fast_rate_hz: 250
  watchdog:
    joint_timeout_ticks: 125
