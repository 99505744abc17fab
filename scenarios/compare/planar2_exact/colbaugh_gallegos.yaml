name: planar2_exact_colbaugh_gallegos
description: The demo (planar arm, soft joints, circle) under colbaugh_gallegos; model-based controllers
  get the exact nominal model. Compare with `rlfj compare scenarios/compare/planar2_exact/*.yaml`.
robot:
  urdf: ../../../robots/planar2.urdf
  gravity: [0.0, -9.81, 0.0]
  joints:
    default:
      stiffness: 100.0
      damping: 0.0
      rotor_inertia: 0.05
  initial:
    q: [0.0, 1.5]
task:
  frame: ee
  coordinates:
  - x
  - y
trajectory:
  type: circle
  center: [1.2, 0.6]
  radius: 0.3
  axes:
  - x
  - y
  angular_velocity: 1.0
  ramp: 2.0
  start_angle: 0.0
controller:
  type: colbaugh_gallegos
  rate: 10000.0
  nominal_stiffness: 100.0
  gains:
    k1: 0.1
    k2: 2.0
    gamma: 20.0
    ka: 1.0
    epsilon: 1.0
    lambda: 50.0
    sigma: [0.1, 0.1, 0.1]
    beta: [2000.0, 2000.0, 2000.0]
    b: 1.0
    f0: 0.0
simulation:
  duration: 11.5
  dt: 0.0001
criteria:
- name: tracking
  type: error_ball
  after: 5.0
  radius: 0.002
- name: torque
  type: signal_bound
  signal: u
  max_abs: 1000.0
