# uvmsd configuration: ODIN (University of Hawaii sphere AUV) carrying a Reach Bravo 7 arm.
#
# Read with `uvmsd check-config config/odin.yaml`. Every key is checked: an unknown or misspelt
# key is an error, and every problem is reported as `FILE:LINE: key.path: expected ..., found ...`.
# Units are SI, angles in radians. Frames (docs/conventions.md): inertial NED; vehicle body frame FRD
# at the sphere's centre (x forward, y right, z down). Vectors are lists; a 3x3 or 6x6 matrix is
# a list of rows, or just its diagonal (3 or 6 numbers). Keys marked "default" may be omitted.
#
# Sources:
#   [ODIN]  "ODIN (with Garbi thrusters)" dynamics config of the UWSim era (University of Hawaii
#           ODIN sphere): radius 0.286 m, 98 kg, CG 0.05 m below CB, inertia diag(8, 8, 8),
#           added mass 49 kg per translational axis, damping 0/130 (linear), 148/180 (quadratic),
#           8 thrusters of ~150 N with a 0.2 s first-order lag.
#   [BRAVO] Blueprint Lab Reach Bravo 7 datasheet / kinematics: standard DH table (mm), link
#           masses 1.85 (base), 1.62, 2.12, 1.33, 1.33, 0.97, 1.09 kg, jaws 0.64 kg (10.95 kg in
#           total), 5.62 L displaced volume in total.
#   Estimated (not published): link inertias, link hydrodynamics, joint limits, trim foam.

name: odin                        # zenoh key prefix (uvms/odin/...) and MCAP file stem

environment:
  gravity: 9.81                   # m/s^2                             (default 9.81)
  water_density: 1025.0           # kg/m^3, sea water                 (default 1025.0)
  current: [0, 0, 0]              # m/s, inertial NED, constant        (default [0, 0, 0])

# ---------------------------------------------------------------------------------- vehicle
# A rigid body: mass (kg, > 0), center_of_gravity (m, body frame), inertia (kg m^2 about the
# CG, body axes; symmetric positive definite, principal moments obeying I1 + I2 >= I3),
# volume (m^3 displaced, > 0), center_of_buoyancy (m); at the CB, in body axes: added_mass
# (6 or 6x6, [linear; angular], symmetric positive semi-definite), linear_damping and
# quadratic_damping (6 each, >= 0): damping wrench (D_lin + D_quad |v|) v, elementwise.
vehicle:
  # [ODIN] 98 kg, plus the Bravo base link (1.85 kg, first DH row), which is rigidly mounted
  # and so folded into the vehicle with its CG at the arm mount (manipulator.mount.xyz):
  #   mass = 98 + 1.85 = 99.85 kg
  mass: 99.85
  #   CG = (98 [0, 0, 0.05] + 1.85 [0.0675, 0, 0.34145]) / 99.85
  center_of_gravity: [0.0012506, 0, 0.0553999]
  # [ODIN] diag(8, 8, 8) about the sphere's CG, moved to the combined CG (parallel axis),
  # plus the base link as a point mass at the mount: 3x3, symmetric.
  inertia:
    - [8.154233, 0, -0.035721]
    - [0, 8.162506, 0]
    - [-0.035721, 0, 8.008273]
  # TRIM. The sphere (r = 0.286 m) displaces 0.0979911 m^3 and the base link 0.000949 m^3
  # ([BRAVO] 5.62 L x 1.85/10.95). The whole system must be neutrally buoyant, so trim foam
  # (2.68 L, placed to keep the CB at the centre) makes up the rest:
  #   volume = (99.85 + 9.10 kg of links) / 1025 kg/m^3 - 0.0046705 m^3 of links
  #          = 0.1016221806 m^3
  # Residual (dry mass - rho V) / dry mass = +2.5e-10 (check-config prints it).
  volume: 0.1016221806
  center_of_buoyancy: [0, 0, 0]   # the sphere's centre; CG 5 cm below it = pendulum stability
  added_mass: [49, 49, 49, 0, 0, 0]                 # [ODIN] ~ 1/2 rho V of the sphere
  linear_damping: [0, 0, 0, 130, 130, 130]          # [ODIN] N/(m/s), N m/(rad/s)
  # [ODIN] N/(m/s)^2, N m/(rad/s)^2. Cross-check: 1/2 rho Cd A with Cd 0.47 gives 60.
  quadratic_damping: [148, 148, 148, 180, 180, 180]
  # [ODIN] 8 thrusters: force = direction * thrust at position (body frame), thrust limited to
  # max_thrust (N, > 0), first-order lag time_constant (s, default 0.2). direction is
  # normalized on load. Levers [ODIN]: 0.4 m for surge/sway (yaw), 0.35 m for heave
  # (roll/pitch). Default: no thrusters.
  thrusters:
    - {position: [0, -0.4, 0], direction: [1, 0, 0], max_thrust: 150.0, time_constant: 0.2}  # surge, port
    - {position: [0, 0.4, 0], direction: [1, 0, 0], max_thrust: 150.0, time_constant: 0.2}   # surge, starboard
    - {position: [-0.4, 0, 0], direction: [0, 1, 0], max_thrust: 150.0, time_constant: 0.2}  # sway, aft
    - {position: [0.4, 0, 0], direction: [0, 1, 0], max_thrust: 150.0, time_constant: 0.2}   # sway, fore
    - {position: [0.35, 0, 0], direction: [0, 0, 1], max_thrust: 150.0, time_constant: 0.2}  # heave, fore
    - {position: [-0.35, 0, 0], direction: [0, 0, 1], max_thrust: 150.0, time_constant: 0.2} # heave, aft
    - {position: [0, 0.35, 0], direction: [0, 0, 1], max_thrust: 150.0, time_constant: 0.2}  # heave, starboard
    - {position: [0, -0.35, 0], direction: [0, 0, 1], max_thrust: 150.0, time_constant: 0.2} # heave, port

# ------------------------------------------------------------------------------ manipulator
# Standard (distal) DH: T_{i-1,i} = Rz(q_i + theta_offset) Tz(d) Tx(a) Rx(alpha).
# [BRAVO] DH table, mm (d, theta, a, alpha), ts = 0.0179 rad:
#   (41.45, 0, 67.5, pi)                 fixed base offset      -> mount
#   (-117.48, q1+pi, 46.0, -pi/2) ... (-224.16, q6, 0, pi/2)    -> links 1..6
#   (0, -pi/2, 120, 0)                   fixed tool row         -> end_effector
manipulator:
  # ^B T_0, DH frame 0 in the body frame (xyz m, rpy rad, R = Rz(yaw) Ry(pitch) Rx(roll);
  # default identity). The arm hangs below the sphere, attached at z = 0.3 m (FRD, down):
  #   Tz(0.3) Rz(0) Tz(0.04145) Tx(0.0675) Rx(pi) = xyz [0.0675, 0, 0.34145], rpy [pi, 0, 0]
  mount: {xyz: [0.0675, 0, 0.34145], rpy: [3.141592653589793, 0, 0]}
  # One entry per joint, base to tip; a link is a body (keys as for the vehicle) given in its
  # DH frame i, plus name (default joint<i>), dh (a m, alpha rad, d m, theta_offset rad; each
  # default 0) and joint limits (min/max rad, default -pi/pi; max_velocity rad/s, default 2.0;
  # max_torque N m, default 20.0).
  #
  # Estimated, not published:
  #   - each link is a solid cylinder of radius 0.04 m along the segment from the previous DH
  #     origin to its own (in DH frame i the previous origin is at -[a, d sin(alpha),
  #     d cos(alpha)]); CG = CB = the segment's middle; inertia of that cylinder about the CG
  #     in DH frame i axes (principal moments >= 1e-4 kg m^2). The jaws (0.64 kg) are lumped
  #     into the last link.
  #   - volume: [BRAVO] 5.62 L shared in proportion to mass (V_i = 5.62 L m_i / 10.95 kg).
  #   - added mass: rho pi r^2 L across the segment (potential-flow cylinder), 0 along it and
  #     0 rotational; a 3x3 block in DH axes when the segment is oblique (rounded to 1e-6,
  #     its diagonal rounded up to keep it positive semi-definite).
  #   - quadratic damping: 1/2 rho Cd (0.08 m x L) with Cd = 1.0 across the segment, 0.1 of that
  #     along it, projected on the DH axes (D_k = D_across (1 - u_k^2) + D_along u_k^2, u the
  #     segment direction); 0.01 on rotation. Linear damping 0.5 on translation.
  #   - joint limits: +-3.05 rad (clear of the +-pi wrap), 2.0 rad/s, 30 N m for joints 1-3 and
  #     20 N m for joints 4-6 (Reach does not publish torque limits).
  links:
    - name: shoulder_yaw
      # DH row 2 (d, theta, a, alpha) = (-117.48, q1+pi, 46.0, -pi/2); segment length 0.1262 m
      dh: {a: 0.046, alpha: -1.5707963267948966, d: -0.11748, theta_offset: 3.141592653589793}
      joint: {min: -3.05, max: 3.05, max_velocity: 2.0, max_torque: 30.0}
      mass: 1.62
      center_of_gravity: [-0.023, -0.05874, 0]
      inertia: [[0.002597, -0.00051, 0], [-0.00051, 0.001496, 0], [0, 0, 0.002797]]
      volume: 8.314521e-04
      center_of_buoyancy: [-0.023, -0.05874, 0]
      added_mass:
        - [0.563617, -0.220687, 0, 0, 0, 0]
        - [-0.220687, 0.086412, 0, 0, 0, 0]
        - [0, 0, 0.650028, 0, 0, 0]
        - [0, 0, 0, 0, 0, 0]
        - [0, 0, 0, 0, 0, 0]
        - [0, 0, 0, 0, 0, 0]
      linear_damping: [0.5, 0.5, 0.5, 0, 0, 0]
      quadratic_damping: [4.554, 1.136, 5.173, 0.01, 0.01, 0.01]
    - name: shoulder_pitch
      # DH row 3 (d, theta, a, alpha) = (0, q2-pi/2+ts, 290.82, 0); segment length 0.2908 m
      dh: {a: 0.29082, alpha: 0.0, d: 0, theta_offset: -1.5528963267948965}
      joint: {min: -3.05, max: 3.05, max_velocity: 2.0, max_torque: 30.0}
      mass: 2.12
      center_of_gravity: [-0.14541, 0, 0]
      inertia: [0.001696, 0.01579, 0.01579]
      volume: 1.088073e-03
      center_of_buoyancy: [-0.14541, 0, 0]
      added_mass: [0, 1.498366, 1.498366, 0, 0, 0]
      linear_damping: [0.5, 0.5, 0.5, 0, 0, 0]
      quadratic_damping: [1.192, 11.924, 11.924, 0.01, 0.01, 0.01]
    - name: elbow_pitch
      # DH row 4 (d, theta, a, alpha) = (0, q3-pi/2-ts, 40.8, -pi/2); segment length 0.0408 m
      dh: {a: 0.0408, alpha: -1.5707963267948966, d: 0, theta_offset: -1.5886963267948966}
      joint: {min: -3.05, max: 3.05, max_velocity: 2.0, max_torque: 30.0}
      mass: 1.33
      center_of_gravity: [-0.0204, 0, 0]
      inertia: [0.001064, 0.000716, 0.000716]
      volume: 6.826119e-04
      center_of_buoyancy: [-0.0204, 0, 0]
      added_mass: [0, 0.21021, 0.21021, 0, 0, 0]
      linear_damping: [0.5, 0.5, 0.5, 0, 0, 0]
      quadratic_damping: [0.167, 1.673, 1.673, 0.01, 0.01, 0.01]
    - name: forearm_roll
      # DH row 5 (d, theta, a, alpha) = (-160.26, q4+pi, 40.8, -pi/2); segment length 0.1654 m
      dh: {a: 0.0408, alpha: -1.5707963267948966, d: -0.16026, theta_offset: 3.141592653589793}
      joint: {min: -3.05, max: 3.05, max_velocity: 2.0, max_torque: 20.0}
      mass: 1.33
      center_of_gravity: [-0.0204, -0.08013, 0]
      inertia: [[0.003411, -0.000597, 0], [-0.000597, 0.001216, 0], [0, 0, 0.003563]]
      volume: 6.826119e-04
      center_of_buoyancy: [-0.0204, -0.08013, 0]
      added_mass:
        - [0.80017, -0.203712, 0, 0, 0, 0]
        - [-0.203712, 0.051863, 0, 0, 0, 0]
        - [0, 0, 0.852032, 0, 0, 0]
        - [0, 0, 0, 0, 0, 0]
        - [0, 0, 0, 0, 0, 0]
        - [0, 0, 0, 0, 0, 0]
      linear_damping: [0.5, 0.5, 0.5, 0, 0, 0]
      quadratic_damping: [6.409, 1.049, 6.78, 0.01, 0.01, 0.01]
    - name: wrist_pitch
      # DH row 6 (d, theta, a, alpha) = (0, q5, 40.8, -pi/2); segment length 0.0408 m
      dh: {a: 0.0408, alpha: -1.5707963267948966, d: 0, theta_offset: 0}
      joint: {min: -3.05, max: 3.05, max_velocity: 2.0, max_torque: 20.0}
      mass: 0.97
      center_of_gravity: [-0.0204, 0, 0]
      inertia: [0.000776, 0.000523, 0.000523]
      volume: 4.978447e-04
      center_of_buoyancy: [-0.0204, 0, 0]
      added_mass: [0, 0.21021, 0.21021, 0, 0, 0]
      linear_damping: [0.5, 0.5, 0.5, 0, 0, 0]
      quadratic_damping: [0.167, 1.673, 1.673, 0.01, 0.01, 0.01]
    - name: wrist_roll
      # DH row 7 (d, theta, a, alpha) = (-224.16, q6, 0, pi/2); segment length 0.2242 m
      dh: {a: 0, alpha: 1.5707963267948966, d: -0.22416, theta_offset: 0}
      joint: {min: -3.05, max: 3.05, max_velocity: 2.0, max_torque: 20.0}
      mass: 1.73                        # 1.09 link + 0.64 jaws
      center_of_gravity: [0, 0.11208, 0]
      inertia: [0.007936, 0.001384, 0.007936]
      volume: 8.879087e-04
      center_of_buoyancy: [0, 0.11208, 0]
      added_mass: [1.15492, 0, 1.15492, 0, 0, 0]
      linear_damping: [0.5, 0.5, 0.5, 0, 0, 0]
      quadratic_damping: [9.191, 0.919, 9.191, 0.01, 0.01, 0.01]
  # Tool frame in the last DH frame (default identity): the fixed tool row
  #   Rz(-pi/2) Tz(0) Tx(0.12) Rx(0) = xyz [0, -0.12, 0], rpy [0, 0, -pi/2]
  end_effector: {xyz: [0, -0.12, 0], rpy: [0, 0, -1.5707963267948966]}

# ---------------------------------------------------------------------------------- control
# Every key of ControlSettings (uvmsd/control/settings.py, documented there) may be set here.
control:
  controller: two_time_scale      # two_time_scale | no_damping | fixed_base (default two_time_scale)
  # u_slow (Eqs. 64-65) damps the translation only: ODIN's rotation is overdamped (CG 5 cm below
  # CB, 130 N m s/rad) and the arm's coupling to yaw is tiny, while translation has no restoring
  # force at all (docs/physics.md).
  damp_dofs: [u, v, w]
  K_d: [1, 1, 1, 1, 1, 1]         # 1/s, Eq. 65 (docs/closed-loop.md's arm-swing sweep shows the trade)
  u_slow_limit: 20.0              # rad/s^2
  # Eq. 57 as a gate: u_slow is on only while its authority over the vehicle's acceleration
  # (smallest singular value of (M11^-1 M12)[u v w], m/rad) is above u_slow_gate_on, off again
  # below u_slow_gate_off. ODIN + Bravo: 0.003 m/rad, so u_slow stays off and two_time_scale
  # costs no tool accuracy (docs/damping.md: the map of when active damping pays).
  u_slow_gate_on: 0.05            # m/rad
  u_slow_gate_off: 0.04           # m/rad
  K_I: [200, 200, 200, 200, 200, 200]   # 1/s^3: integral added to Eq. 62 (PID); 0 = the paper's PD law

# ------------------------------------------------------------------------------------- loop
loop:
  fast_rate_hz: 500.0             # Hz, manipulator task, 1..1000      (default 500)
  slow_rate_hz: 50.0              # Hz, vehicle task; fast/slow must be an integer (default 50)
  motion:                         # every commanded motion (ruckig; uvmsd/config/loop.py)
    max_speed: 0.1                # m/s, tool moves: norm of the tool velocity (default 0.1)
    max_acceleration: 0.25        # m/s^2 (default 0.25)
    max_jerk: 1.0                 # m/s^3 (default 1.0)
    max_angular_speed: 0.5        # rad/s (default 0.5)
    joint_speed: 0.25             # joint moves: share of each joint's max_velocity (default 0.25)
    joint_acceleration: 1.0       # rad/s^2 per joint (default 1.0)
    joint_jerk: 5.0               # rad/s^3 per joint (default 5.0)
    abort_error: 0.1              # m: a tool move this far off stops into the joint hold (default 0.1)
    abort_joint_error: 0.3        # rad: the same for a joint move (default 0.3)
  joint_hold: {stiffness: 25.0, damping: 10.0}   # 1/s^2, 1/s: PD through the linearized arm (critical)

# -------------------------------------------------------------------------------- postures
# Named arm postures (rad, one per link, inside each joint's limits by at least
# control.joint_position_margin): `home` is where missions and scenarios start (the daemon
# homes the arm there in joint space first when it is elsewhere), `stow` folds the tool under
# the sphere; commands `home`, `stow`, {"mode": "posture", "name": ...}; `uvmsd run --posture`.
postures:
  home: [1.17, 1.27, -1.37, 1.45, 1.51, 0.84]    # tool ahead, right and below the sphere
  stow: [1.17, 2.2, -1.2, 1.45, 1.0, 0.84]       # tool under the sphere, elbow folded

# -------------------------------------------------------------------------------- telemetry
telemetry:
  enabled: true                   # (default true)
  # The live view (docs/live-view.md): a Foxglove WebSocket server in the telemetry process.
  # Loopback by default; on a vehicle set host to the tether address to reach it from shore.
  foxglove: {enabled: true, host: 127.0.0.1, port: 8765}

# ---------------------------------------------------------------------------------- backend
backend:
  kind: sim                       # sim (in-process ODIN) | hardware (the drivers below)
  mavlink:
    url: "udpin:0.0.0.0:14550"    # pymavlink connection string (default)
    target_system: 1              # autopilot system id, 1..255 (default 1)
    target_component: 1           # autopilot component id, 0..255 (default 1)
    source_system: 1              # our system id, 1..255 (default 1, the vehicle's)
    source_component: 191         # our component id (default 191, MAV_COMP_ID_ONBOARD_COMPUTER)
  # CAN joints in MIT mode (docs/protocols.md). Unused while kind is sim; with kind hardware there
  # must be one joint per manipulator link, in the same order.
  can:
    buses:
      # interface: socketcan | socketcand | virtual; host/port only for socketcand (defaults
      # 127.0.0.1, 29536 = `uvmsd canhub`); bitrate bit/s (default 1000000).
      - {name: arm, interface: socketcand, channel: can0, host: 127.0.0.1, port: 29536, bitrate: 1000000}
    reply_id: 0                   # arbitration id the nodes reply on; byte 0 = node id (default 0)
    # bus: a name from buses; node_id 0..255, unique per bus, not reply_id. The [min, max]
    # ranges map the packed integers (defaults shown).
    joints:
      - {bus: arm, node_id: 1, position: [-12.5, 12.5], velocity: [-10, 10], torque: [-30, 30], kp: [0, 500], kd: [0, 5]}
      - {bus: arm, node_id: 2, position: [-12.5, 12.5], velocity: [-10, 10], torque: [-30, 30], kp: [0, 500], kd: [0, 5]}
      - {bus: arm, node_id: 3, position: [-12.5, 12.5], velocity: [-10, 10], torque: [-30, 30], kp: [0, 500], kd: [0, 5]}
      - {bus: arm, node_id: 4, position: [-12.5, 12.5], velocity: [-10, 10], torque: [-30, 30], kp: [0, 500], kd: [0, 5]}
      - {bus: arm, node_id: 5, position: [-12.5, 12.5], velocity: [-10, 10], torque: [-30, 30], kp: [0, 500], kd: [0, 5]}
      - {bus: arm, node_id: 6, position: [-12.5, 12.5], velocity: [-10, 10], torque: [-30, 30], kp: [0, 500], kd: [0, 5]}
