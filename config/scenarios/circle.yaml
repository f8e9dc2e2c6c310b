# circle: the tool draws a vertical circle of 0.1 m radius at 0.2 Hz in front of the vehicle.
# The arm's own motion pushes the passive vehicle back and forth; a controller that treats the
# base as fixed draws the circle in the moving vehicle frame, the two-time-scale controller in
# the inertial frame.
purpose: tool circle, 0.1 m radius at 0.2 Hz, passive vehicle; tracking on a floating base
duration: 16.0
seed: 2
posture: home                          # start posture (config postures:); homed there first when away
initial:
  q: [1.17, 1.27, -1.37, 1.45, 1.51, 0.84]   # rad: tool ahead, right and below the sphere, mid-workspace
reference:
  kind: circle
  start: 1.0
  radius: 0.1                           # m
  plane: yz                             # east-down plane: a vertical circle across the bow
  frequency_hz: 0.2
  ramp: 1.0                             # s, the radius grows smoothly from 0
