# current: station keeping in a 0.2 m/s current. A passive vehicle would drift away with the
# water, so the vehicle's P-type controller (Eq. 48) holds its pose through the thrusters while
# the arm holds the tool in the inertial frame (Eq. 53 with the K_v term in h*).
purpose: station keeping in a 0.2 m/s current with the vehicle P controller (Eq. 48)
duration: 20.0
seed: 5
current: [0.2, 0.0, 0.0]                # m/s, NED: from the south, flowing north
vehicle_gain: [300, 300, 300, 60, 60, 60]   # K_v, N/m and N m/rad
# Eq. 48 is P only: against the thrusters' 0.2 s lag and 10 Hz position fixes it oscillates
# with a growing amplitude; a damping term on eta_dot (K_vd, N s/m, N m s/rad) settles it
vehicle_damping: [300, 300, 300, 30, 30, 30]
posture: home                          # start posture (config postures:); homed there first when away
initial:
  q: [1.17, 1.27, -1.37, 1.45, 1.51, 0.84]   # rad: tool ahead, right and below the sphere, mid-workspace
reference:
  kind: hold
