name: planar2_wrong_model_pd_gravity
description: 'The demo under pd_gravity with a wrong nominal model: joint stiffness 70 instead of 100
  N m/rad, and a distal link (with its payload) 30% heavier than the plant''s (controller.model). Its
  feed-forward is built on the model: error ball about 0.3 m. Expected to fail the demo''s 2 mm ball.'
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
  type: pd_gravity
  rate: 1000.0
  gains:
    kp: 200.0
    kd: 10.0
  model:
    joints:
      default:
        stiffness: 70.0
    mass_scale:
      link2: 1.3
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
expect: fail
