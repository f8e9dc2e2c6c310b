# reach: the tool moves to a point 0.3 m away (a jerk-limited move of 2 s) and holds it.
# Passive vehicle, no disturbance but the sensing noise: shows that the operational-space loop
# converges on a floating base (the vehicle recoils as the arm moves) and settles on the target.
purpose: tool step to a point 0.3 m away on a passive vehicle; convergence and settling
duration: 8.0
seed: 1
posture: home                          # start posture (config postures:); homed there first when away
initial:
  q: [1.17, 1.27, -1.37, 1.45, 1.51, 0.84]   # rad: tool ahead, right and below the sphere, mid-workspace
reference:
  kind: move
  start: 1.0                            # s
  offset: [0.0, 0.0, -0.3]              # m, NED: 0.3 m up (reachable at the same orientation)
  duration: 2.0                         # s
