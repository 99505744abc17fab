name: singular_perturbation_stiff
description: 'Spong''s composite control (rigid computed torque on the slow model plus damping of the
  deflection rate) on stiff joints (K = 1000 N m/rad), where the singular perturbation argument applies:
  it tracks the circle to better than 1e-4 m. On the demo''s soft joints (scenarios/compare/planar2_exact/)
  its error is about ten times larger.'
robot:
  urdf: ../../robots/planar2.urdf
  gravity: [0.0, -9.81, 0.0]
  joints:
    default:
      stiffness: 1000.0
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
  duration: 9.0
  dt: 0.0001
criteria:
- name: tracking
  type: error_ball
  after: 2.5
  radius: 0.0002
- name: torque
  type: signal_bound
  signal: u
  max_abs: 100.0
