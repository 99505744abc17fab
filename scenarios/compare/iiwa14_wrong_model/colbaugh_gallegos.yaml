name: iiwa14_wrong_model_colbaugh_gallegos
description: 'The iiwa 14 path under colbaugh_gallegos with a wrong nominal model: every joint stiffness
  30% low and every link (with the payload) 30% heavy (controller.model). The paper''s controller uses
  no model: the same run as iiwa14_exact.'
robot:
  urdf: ../../../robots/iiwa14.urdf
  gravity: [0.0, 0.0, -9.81]
  joints:
    default:
      stiffness: 5000.0
      damping: 2.0
      rotor_inertia: 0.6
    joint1:
      stiffness: 8000.0
      damping: 10.0
      rotor_inertia: 1.0
    joint2:
      stiffness: 8000.0
      damping: 10.0
      rotor_inertia: 1.0
    joint5:
      stiffness: 3000.0
      rotor_inertia: 0.3
    joint6:
      stiffness: 2000.0
      rotor_inertia: 0.2
    joint7:
      stiffness: 2000.0
      rotor_inertia: 0.2
  initial:
    q: [0.0, 0.7, 0.0, -1.5, 0.0, 0.94, 0.0]
task:
  frame: tool0
  coordinates:
  - x
  - y
  - z
  - roll
  - pitch
  - yaw
  augment:
  - name: psi
    type: arm_angle
    shoulder: link2
    elbow: link4
    wrist: link6
    desired:
      type: waypoints
      times: [1.5, 3.0, 4.5]
      points: [0.0, 0.3, 0.0]
trajectory:
  type: waypoints
  axes:
  - x
  - y
  - z
  times: [1.5, 2.25, 3.0, 3.75, 4.5]
  points:
  - [0.594, 0.0, 0.32]
  - [0.594, 0.1, 0.4]
  - [0.52, 0.0, 0.45]
  - [0.594, -0.1, 0.4]
  - [0.594, 0.0, 0.32]
controller:
  type: colbaugh_gallegos
  rate: 5000.0
  nominal_stiffness: [8000.0, 8000.0, 5000.0, 5000.0, 3000.0, 2000.0, 2000.0]
  gains:
    k1: 0.1
    k2: 2.0
    gamma: 10.0
    ka: 0.1
    epsilon: 1.0
    lambda: 50.0
    sigma: [0.01, 0.01, 0.01]
    beta: [6000.0, 500.0, 500.0]
    b: 1.0
    f0: 0.0
simulation:
  duration: 5.0
  dt: 0.0002
criteria:
- name: tracking
  type: error_ball
  after: 1.5
  radius: 0.01
- name: final
  type: error_ball
  after: 4.75
  radius: 0.001
- name: torque
  type: signal_bound
  signal: u
  max_abs: 500.0
- name: away_from_singular
  type: min_singular_value
  min: 0.05
