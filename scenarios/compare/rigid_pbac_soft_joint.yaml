name: rigid_pbac_soft_joint
description: 'The paper''s adaptive law applied as if the joints were rigid (u = T_d) on the demo''s soft
  joints (K = 100 N m/rad, no damping). Nothing damps the rotor-spring mode: the arm oscillates with growing
  amplitude and the run stops within half a second (the Jacobian goes singular or the state non-finite),
  far from the error ball. Expected to fail: this is what ignoring the flexibility costs.'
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
  type: rigid_pbac
  rate: 1000.0
  gains:
    k1: 0.1
    k2: 2.0
    gamma: 20.0
    sigma: [0.1, 0.1, 0.1]
    beta: [2000.0, 2000.0, 2000.0]
simulation:
  duration: 9.0
  dt: 0.0001
criteria:
- name: tracking
  type: error_ball
  after: 2.0
  radius: 0.002
expect: fail
