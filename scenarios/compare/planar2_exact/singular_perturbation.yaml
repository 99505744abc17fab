name: planar2_exact_singular_perturbation
description: The demo (planar arm, soft joints, circle) under singular_perturbation; model-based controllers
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
  type: singular_perturbation
  rate: 1000.0
  gains:
    kp: 100.0
    kd: 20.0
    kv: 2.0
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
