name: iiwa14_waypoints_arm_angle
description: >
  KUKA LBR iiwa 14 with flexible joints: the tool follows a closed 3-D path (up and left, back
  and up, right, down to the start) with its orientation held, while configuration control
  turns the arm angle (the elbow's self-motion about the shoulder-wrist line) out by 0.3 rad
  and back.
robot:
  urdf: ../robots/iiwa14.urdf
  gravity: [0.0, 0.0, -9.81]
  # Stiffness 2e3..8e3 N m/rad: the range identified for the harmonic-drive joints of
  # lightweight arms of this size (stiffer at the base). Rotor inertia, reflected to the link
  # side (gear ratio^2 x motor inertia, ratio 100..160): 1.0 kg m^2 at the base down to 0.2 at
  # the wrist. Transmission damping D: 10 N m s/rad at joints 1-2, 2 elsewhere (about 5..70 %
  # of critical for the link-side modes); the wrist joints need it (see the controller below).
  joints:
    default: {stiffness: 5000.0, damping: 2.0, rotor_inertia: 0.6}
    joint1: {stiffness: 8000.0, damping: 10.0, rotor_inertia: 1.0}
    joint2: {stiffness: 8000.0, damping: 10.0, rotor_inertia: 1.0}
    joint5: {stiffness: 3000.0, rotor_inertia: 0.3}
    joint6: {stiffness: 2000.0, rotor_inertia: 0.2}
    joint7: {stiffness: 2000.0, rotor_inertia: 0.2}
  initial:
    q: [0.0, 0.7, 0.0, -1.5, 0.0, 0.94, 0.0]   # elbow up, tool pointing down, arm angle 0
task:
  frame: tool0
  coordinates: [x, y, z, roll, pitch, yaw]     # not given by the trajectory: held
  augment:
    - name: psi
      type: arm_angle
      shoulder: link2
      elbow: link4
      wrist: link6
      desired: {type: waypoints, times: [1.5, 3.0, 4.5], points: [0.0, 0.3, 0.0]}
trajectory:
  type: waypoints
  axes: [x, y, z]
  times: [1.5, 2.25, 3.0, 3.75, 4.5]
  points:
    - [0.594, 0.0, 0.320]
    - [0.594, 0.10, 0.400]
    - [0.520, 0.0, 0.450]
    - [0.594, -0.10, 0.400]
    - [0.594, 0.0, 0.320]
controller:
  # The adaptive f starts at zero, so the arm first sags under its own weight (~2 cm) until f
  # has learned gravity; the path starts at 1.5 s, when that is done.
  #
  # Why these gains: one scalar gain set acts on every task coordinate, and the yaw coordinate
  # is driven almost alone by joint 7, whose link inertia (0.001 kg m^2) is 1e4 times smaller
  # than the arm's. Sweeps (short runs, this path):
  #   gamma = 20 diverges within 0.03 s for every beta tried (the filtered damping
  #     k1 gamma^3 / 2 = 400 is far too much for the wrist), also with lambda = 300, ka = 0.2;
  #   gamma = 10, no transmission damping: beta_1 = 500..800 is stable (errors 0.1 m while
  #     moving), 1500 diverges at 0.3 s; [800, 200, 200] diverges at 3.4 s;
  #   gamma = 10 with the damping above: beta_1 = 1500 -> 25 mm, 3000 -> 7.4 mm, 6000 ->
  #     3.6 mm (max |e| over the last 1.25 s); 9000 stays bounded but with torque bursts of
  #     4e5 N m and 94 mm errors; 12000 diverges at 0.06 s. These gains without the
  #     transmission damping diverge at 0.06 s.
  # beta_1 = 6000 is two thirds of the first bad value. beta_2,3 (the A, B laws) = 500: 200 is
  # stable too but tracks worse while moving.
  type: colbaugh_gallegos
  rate: 5000.0
  nominal_stiffness: [8000.0, 8000.0, 5000.0, 5000.0, 3000.0, 2000.0, 2000.0]
  gains: {k1: 0.1, k2: 2.0, gamma: 10.0, ka: 0.1, epsilon: 1.0, lambda: 50.0,
          sigma: [0.01, 0.01, 0.01], beta: [6000.0, 500.0, 500.0], b: 1.0, f0: 0.0}
simulation:
  duration: 5.0
  dt: 2.0e-4
criteria:
  # e mixes metres (x, y, z) and radians (roll, pitch, yaw, psi)
  - {name: tracking, type: error_ball, after: 1.5, radius: 0.01}
  - {name: final, type: error_ball, after: 4.75, radius: 0.001}
  - {name: torque, type: signal_bound, signal: u, max_abs: 500.0}
  - {name: away_from_singular, type: min_singular_value, min: 0.05}
