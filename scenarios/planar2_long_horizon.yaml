# The demo (planar2_circle.yaml: the same arm, path and gains) run for ten laps of the circle
# (64 s), to show that the adaptive terms f, A, B settle and stay bounded, and that the error
# ball of the first laps still holds in the last ones: sigma = 0.1 (the leakage of (5)) keeps
# f, A, B from drifting, and they follow the same periodic course lap after lap.
# Measured (64 s): ball 1.27 mm over [5, 20), 1.16 mm over [44, 64); after t = 20 s max ||f||
# 14.3, max ||A||_F 2.75, max ||B||_F 2.78 (the bounds below leave about 40 %). The peaks of
# ||A|| and ||B|| per lap rise over the first four laps (1.8 -> 2.75) and then settle, within
# 0.1 % from lap to lap by the last laps (the leakage sigma = 0.1 acts over about 1/sigma = 10 s).
extends: planar2_circle.yaml
name: planar2_long_horizon
description: The demo circle for ten laps (64 s); the adaptive terms settle and stay bounded.
simulation:
  duration: 64.0
criteria:
  - {name: early_laps, type: error_ball, after: 5.0, before: 20.0, radius: 0.002}
  - {name: late_laps, type: error_ball, after: 44.0, radius: 0.002}
  - {name: torque, type: signal_bound, signal: u, max_abs: 1000.0}
  - {name: f_settled, type: signal_bound, signal: f_norm, after: 20.0, max_abs: 20.0}
  - {name: A_settled, type: signal_bound, signal: A_norm, after: 20.0, max_abs: 4.0}
  - {name: B_settled, type: signal_bound, signal: B_norm, after: 20.0, max_abs: 4.0}
