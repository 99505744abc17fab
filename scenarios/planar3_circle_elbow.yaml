name: planar3_circle_elbow
description: >
  Three-link planar flexible-joint arm (redundant: 3 joints, 2 end-effector coordinates) tracks
  a circle with its end effector while configuration control moves the elbow: the third task
  coordinate is the height of the elbow (the origin of link2), which rises 0.1 m and comes back.
robot:
  urdf: ../robots/planar3.urdf
  gravity: [0.0, -9.81, 0.0]
  joints:
    default: {stiffness: 100.0, damping: 0.0, rotor_inertia: 0.05}
  initial:
    q: [0.6, -0.6, -0.6]       # the IK seed; the IK puts the elbow at its desired 0.45 m
task:
  frame: ee
  coordinates: [x, y]
  augment:                     # n - m = 1 entry
    - name: elbow_y
      type: link_coordinate
      link: link2              # the origin of link2 is the elbow joint j2
      coordinate: y
      desired: {type: waypoints, times: [1.0, 3.0, 5.0], points: [0.45, 0.55, 0.45]}
trajectory:
  type: circle
  center: [1.3, 0.5]
  radius: 0.25
  axes: [x, y]
  angular_velocity: 1.0
  ramp: 2.0
controller:
  # planar2's gains except gamma = 10 (2 s sweeps): with gamma = 20 the arm diverges within
  # 1.5 s, because the outer loop (stiffness k2 gamma^2 = 800, damping ~ k1 gamma^3 / 2 = 400)
  # is too stiff for the light third link (0.04 kg m^2 about j3). In 2 s runs gamma = 10 was
  # at 0.4 mm and stiffer joints with gamma = 20 (K = K_hat = 400) at 1.3 mm; k2 = 0.5 or
  # beta = 500 with gamma = 20 diverge. Over [5, 6) s gamma = 10 is at 0.65 mm, and 5 kHz
  # tracks as well as 10 kHz here (0.65 mm either way) in half the run time. Over a full lap
  # of the circle ([5, 11.5) s) the ball is 2.29 mm (its worst at t = 10.5 s), hence 3 mm.
  type: colbaugh_gallegos
  rate: 5000.0
  nominal_stiffness: 100.0
  gains: {k1: 0.1, k2: 2.0, gamma: 10.0, ka: 1.0, epsilon: 1.0, lambda: 50.0,
          sigma: [0.1, 0.1, 0.1], beta: [2000.0, 2000.0, 2000.0], b: 1.0, f0: 0.0}
simulation:
  duration: 11.5
  dt: 2.0e-4
criteria:
  - {name: tracking, type: error_ball, after: 5.0, radius: 0.003}
  - {name: torque, type: signal_bound, signal: u, max_abs: 1000.0}
  - {name: away_from_singular, type: min_singular_value, min: 0.05}
