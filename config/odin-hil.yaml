# uvmsd configuration for hardware-in-the-loop on loopback: the daemon with backend `hardware`
# (MAVLink + CAN drivers) talking to the simulated ODIN in another process:
#
#   uvmsd canhub &                                   # CAN bus can0 on 127.0.0.1:29536
#   uvmsd run -c config/odin-hil.yaml &              # the daemon first
#   uvmsd sim-server -c config/odin-hil.yaml         # autopilot -> udpout:127.0.0.1:14550
#
# The plant, controller and the rest are config/odin.yaml's: this file is laid over it
# (sections merged key by key, lists replaced whole; see uvmsd/config/engine.py parse_yaml).
# Every other driver option (MAVLink message rates and timeouts, depth sensor, MANUAL_CONTROL
# scaling, CAN reply timeouts) keeps its default: see uvmsd/config/schema.py.
extends: odin.yaml

loop:
  realtime:
    # no spin before each deadline: on two cores shared with the simulated hardware (plant,
    # nodes, hub: ~1.5 cores of Python) a 300 us spin per tick is 15 % of a core taken from
    # them, and it holds the GIL the driver threads need to hand over the joint replies
    spin_us: 0
  watchdog:
    # the simulated joint nodes are one Python process sharing two cores with the daemon, the
    # hub and the telemetry publisher: on a loaded machine their replies come over 100 ms late
    # now and then (a 10-minute soak at 50 ticks faulted once), so 0.5 s here; real MIT-mode
    # nodes answer within a tick: keep the default 5 ticks on a vehicle
    joint_timeout_ticks: 250

backend:
  kind: hardware                  # the drivers, talking to `uvmsd sim-server` + `uvmsd canhub`
  mavlink:
    url: "udpin:127.0.0.1:14550"  # the sim-server sends to it (udpout:127.0.0.1:14550)
