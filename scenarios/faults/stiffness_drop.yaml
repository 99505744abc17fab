# planar2_circle with K = 100 -> 50 N m/rad on j1 and j2 at t = 9 s (the controller's nominal
# stiffness stays 100, so its torque estimate T = K_hat (phi - theta) is now twice too large).
# Every error-ball window covers at least one lap of the circle (6.28 s).
# Measured: max ||e|| 1.33 mm in [2.5, 9), 6.14 mm in [9, 15.5), 4.79 mm in [10, 17.5),
# 2.54 mm in [11, 17.5): the error falls slowly (under 2 mm for good only 8.1 s after the drop).
# Halving j2 alone (or K_j2 x 0.3) changes the error by less than 0.1 mm (measured with the
# drop at 3 s).
name: stiffness_drop
description: Both transmissions lose half their stiffness at t = 9 s; the controller keeps K_hat = 100.
robot:
  urdf: ../../robots/planar2.urdf
  gravity: [0.0, -9.81, 0.0]
  joints:                      # every actuated joint is a flexible joint
    default: {stiffness: 100.0, damping: 0.0, rotor_inertia: 0.05}
    # per-joint override by URDF joint name, e.g.  j2: {stiffness: 80.0}
  initial:
    q: [0.0, 1.5]              # link angles; with a trajectory, the seed of the IK that puts x(0) = x_d(0)
task:
  frame: ee                    # URDF link whose origin is the end effector
  coordinates: [x, y]          # world-frame task coordinates
trajectory:
  type: circle
  center: [1.2, 0.6]
  radius: 0.3
  axes: [x, y]
  angular_velocity: 1.0        # rad/s once the ramp is over
  ramp: 2.0                    # s: the angular rate rises 0 -> angular_velocity as 10u^3-15u^4+6u^5, u=t/ramp
  start_angle: 0.0
controller:
  type: colbaugh_gallegos
  rate: 10000.0                # Hz; the command is held between updates
  nominal_stiffness: 100.0     # T = nominal_stiffness * (phi - theta); omitted: T = phi - theta (the paper's scaling)
  gains: {k1: 0.1, k2: 2.0, gamma: 20.0, ka: 1.0, epsilon: 1.0, lambda: 50.0,
          sigma: [0.1, 0.1, 0.1], beta: [2000.0, 2000.0, 2000.0], b: 1.0, f0: 0.0}
simulation:
  duration: 17.5
  dt: 1.0e-4
criteria:
  - {name: before_drop, type: error_ball, after: 2.5, before: 9.0, radius: 0.002}
  - {name: transient, type: error_ball, after: 9.0, before: 15.5, radius: 0.008}
  - {name: recovering, type: error_ball, after: 10.0, radius: 0.006}
  - {name: settled, type: error_ball, after: 11.0, radius: 0.003}
  - {name: torque, type: signal_bound, signal: u, after: 0.1, max_abs: 100.0}
faults:
  - {name: spring_fatigue, type: stiffness, at: 9.0, scale: 0.5}
