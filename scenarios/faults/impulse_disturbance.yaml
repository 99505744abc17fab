# planar2_circle with an external torque of 100 N m on link 1 for 9.00 <= t < 9.02 s.
# Every error-ball window covers at least one lap of the circle (6.28 s): a lap before the kick,
# a lap from it, a lap from 0.5 s after it.
# Measured: max ||e|| 1.33 mm in [2.5, 9), 10.8 mm right after the kick, back under 2 mm
# 0.14 s after it, 1.64 mm in [9.5, 16); peak |u| 998 N m while rejecting the kick
# (20 N m for 20 ms moves the error by less than 0.4 mm; measured when the kick was at 4 s).
name: impulse_disturbance
description: A 20 ms, 100 N m torque kick on the first link at t = 9 s (an impulse of 2 N m s).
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
  duration: 16.0
  dt: 1.0e-4
criteria:
  - {name: before_kick, type: error_ball, after: 2.5, before: 9.0, radius: 0.002}
  - {name: during_kick, type: error_ball, after: 9.0, before: 15.5, radius: 0.02}
  - {name: back_in_ball, type: error_ball, after: 9.5, radius: 0.002}
  - {name: torque, type: signal_bound, signal: u, after: 0.1, max_abs: 1200.0}
faults:
  - {name: kick, type: torque_disturbance, at: 9.0, until: 9.02, joint: j1, side: link, shape: step, magnitude: 100.0}
