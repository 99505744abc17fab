name: example_task_pd
description: >
  The example plugin (type task_pd, installed from examples/rlfj-example-controller) tracks a
  slow circle on the planar arm without gravity.
robot:
  urdf: ../../robots/planar2.urdf
  gravity: [0.0, 0.0, 0.0]
  joints:
    default: {stiffness: 100.0, damping: 0.0, rotor_inertia: 0.05}
  initial:
    q: [0.0, 1.5]
task:
  frame: ee
  coordinates: [x, y]
trajectory:
  type: circle
  center: [1.2, 0.6]
  radius: 0.3
  axes: [x, y]
  angular_velocity: 0.5
  ramp: 2.0
controller:
  type: task_pd
  rate: 1000.0
  kp: 100.0
  kd: 10.0
  kv: 5.0
simulation:
  duration: 4.0
  dt: 1.0e-4
criteria:
  - {name: tracking, type: error_ball, after: 2.0, radius: 0.005}
  - {name: torque, type: signal_bound, signal: u, max_abs: 100.0}
