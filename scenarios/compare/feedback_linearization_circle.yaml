name: feedback_linearization_circle
description: 'Exact feedback linearization of the task coordinates (Spong 1987) with the full, exact nominal
  model: every coordinate''s error obeys (s + 20)^4 e = 0, driven by x_d up to its fourth derivative.
  The "knows everything" reference: a few 1e-5 m.'
robot:
  urdf: ../../robots/planar2.urdf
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
  type: feedback_linearization
  rate: 1000.0
  gains:
    poles: 20.0
simulation:
  duration: 9.0
  dt: 0.0001
criteria:
- name: tracking
  type: error_ball
  after: 2.5
  radius: 0.0001
- name: torque
  type: signal_bound
  signal: u
  max_abs: 100.0
