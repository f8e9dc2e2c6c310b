# arm-swing: a large, fast fore-and-aft swing of the tool (0.2 m at 0.5 Hz) that pushes the
# passive vehicle around (surge and pitch). This is where the paper's active damping (u_slow, Eqs. 64-66)
# can act: it cancels the vehicle motion that the arm's own motion causes, within the arm's
# travel (docs/physics.md: the arm cannot change the total momentum).
purpose: large fast arm swing pushing the passive vehicle; the active damping trade
duration: 14.0
seed: 3
posture: home                          # start posture (config postures:); homed there first when away
initial:
  q: [1.17, 1.27, -1.37, 1.45, 1.51, 0.84]   # rad: tool ahead, right and below the sphere, mid-workspace
reference:
  kind: swing
  start: 1.0
  amplitude: [0.2, 0.0, 0.0]            # m, NED: north-south (the arm's widest free travel here)
  frequency_hz: 0.5
  ramp: 2.0
