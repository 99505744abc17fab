name: iiwa14_wrong_model_pd_gravity
description: 'The iiwa 14 path under pd_gravity with a wrong nominal model: every joint stiffness 30%
  low and every link (with the payload) 30% heavy (controller.model). Expected to fail.'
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
  type: pd_gravity
  rate: 1000.0
  gains:
    kp: 2000.0
    kd: 50.0
  model:
    joints:
      default:
        stiffness: 3500.0
      joint1:
        stiffness: 5600.0
      joint2:
        stiffness: 5600.0
      joint5:
        stiffness: 2100.0
      joint6:
        stiffness: 1400.0
      joint7:
        stiffness: 1400.0
    mass_scale: 1.3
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
expect: fail
