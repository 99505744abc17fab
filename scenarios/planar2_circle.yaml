name: planar2_circle
description: Two-link planar flexible-joint arm tracks a circle with the paper's controller.
robot:
  urdf: ../robots/planar2.urdf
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
  duration: 11.5
  dt: 1.0e-4
criteria:
  - {name: tracking, type: error_ball, after: 5.0, radius: 0.002}
  - {name: torque, type: signal_bound, signal: u, max_abs: 1000.0}
