# demo: what `make run` shows on the simulated ODIN in real time. The tool traces a 10 cm square
# in the vertical north-down plane ahead of the vehicle (jerk-limited moves within loop.motion),
# pausing at each corner, then returns; each pass is anchored where the passive vehicle (which
# recoils as the arm moves and coasts) has drifted since the start (anchor: vehicle, the default).
purpose: a 10 cm square in the vertical plane with pauses, repeated until stopped
posture: home                          # start posture (config postures:); homed there first when away
initial:
  q: [1.17, 1.27, -1.37, 1.45, 1.51, 0.84]   # rad: simulated plant only (mid-workspace)
repeat: 0                                  # until stopped
steps:
  - {kind: hold, duration: 1.0}              # s
  - {kind: move, offset: [0.1, 0.0, 0.0]}    # m, NED, relative to the tool pose at the start
  - {kind: hold, duration: 0.5}
  - {kind: move, offset: [0.1, 0.0, -0.1]}
  - {kind: hold, duration: 0.5}
  - {kind: move, offset: [0.0, 0.0, -0.1]}
  - {kind: hold, duration: 0.5}
  - {kind: move, offset: [0.0, 0.0, 0.0]}
