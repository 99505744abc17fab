name: open_loop_identification
description: 'An identification run: without gravity, open-loop motor torques (a table of pulses from
  open_loop_torques.csv plus a 0.2 -> 3 Hz chirp on j1 and a square wave on j2) excite the arm. Nothing
  tracks anything; the criteria bound the motion and the joint torques, and the recorded u is exactly
  the commanded signal.'
robot:
  urdf: ../../robots/planar2.urdf
  gravity: [0.0, 0.0, 0.0]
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
controller:
  type: open_loop
  rate: 1000.0
  table:
    file: open_loop_torques.csv
    interpolation: linear
  signals:
  - joint: j1
    shape: chirp
    amplitude: 0.2
    frequency: 0.2
    frequency_end: 3.0
    sweep: 4.0
  - joint: j2
    shape: square
    amplitude: 0.05
    frequency: 0.5
simulation:
  duration: 4.0
  dt: 0.0001
criteria:
- name: motion
  type: signal_bound
  signal: theta
  max_abs: 6.0
- name: joint_torque
  type: signal_bound
  signal: tau_J
  max_abs: 5.0
- name: torque
  type: signal_bound
  signal: u
  max_abs: 1.0
