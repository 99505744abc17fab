name: iiwa14_exact_singular_perturbation
description: The 7-DOF iiwa 14 path of scenarios/iiwa14_waypoints_arm_angle.yaml (3-D path, orientation
  held, arm angle controlled) under singular_perturbation; model-based controllers get the exact nominal
  model.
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
  type: singular_perturbation
  rate: 1000.0
  gains:
    kp: 100.0
    kd: 20.0
    kv: 20.0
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
