# wave: a periodic external wrench on the vehicle (zero net impulse over a period) moves the
# passive ODIN by about +-0.1 m in surge and heave while the tool must hold its pose in the
# inertial frame. A fixed-base controller holds the tool still in the moving vehicle frame, so
# its tool error is the vehicle motion; the two-time-scale controller compensates it with the
# arm, using the vehicle state only at the simulated MAVLink rates and noise.
purpose: hold the tool still in the inertial frame while waves move the passive vehicle
duration: 20.0
seed: 4
posture: home                          # start posture (config postures:); homed there first when away
initial:
  q: [1.17, 1.27, -1.37, 1.45, 1.51, 0.84]   # rad: tool ahead, right and below the sphere, mid-workspace
reference:
  kind: hold
disturbance:
  # F(t) = F0 cos(2 pi t / T) d, zero impulse per period; F0 = A m_eff w^2 is computed from the
  # vehicle's effective mass along d (rigid + added mass, arm locked) so that the passive
  # vehicle swings by about +-A
  wave_amplitude: 0.1                   # m
  wave_direction: [1.0, 0.0, 0.6]       # NED: surge and heave
  wave_period: 6.0                      # s
