# inspect: reach out 20 cm, tilt the tool 0.3 rad about east to look down, hold, come back, once.
purpose: reach out, tilt the tool to look down, hold, return; once
posture: home                          # start posture (config postures:); homed there first when away
initial:
  q: [1.17, 1.27, -1.37, 1.45, 1.51, 0.84]   # rad: simulated plant only (mid-workspace)
repeat: 1
steps:
  - {kind: hold, duration: 0.5}
  - {kind: move, offset: [0.2, 0.0, 0.0], duration: 3.0}          # m NED; at least 3 s
  - {kind: move, offset: [0.2, 0.0, 0.0], rotation: [0.0, 0.3, 0.0]}  # rad, NED axes
  - {kind: hold, duration: 2.0}
  - {kind: move, offset: [0.0, 0.0, 0.0]}
