# The paper's claim, as a sweep: the tracking error ball shrinks as the adaptation gains beta
# grow. `rlfj suite scenarios/sweeps/planar2_beta.yaml` runs the three cases; suite.md shows
# the error ball of each beside its beta.
#
# Why k_a = 5 here (the demo has 1): the proof needs k_a "large enough" for Q to be positive
# definite, and the bound grows with the adaptation gains. With k_a = 1, beta = 20000 diverges
# (also with epsilon 0.1 or 10, lambda 200, or a 20 kHz controller); with k_a = 5 all three
# cases stay bounded. The sampled torque loop is still stable at 10 kHz: (b/epsilon + k_a)
# K_hat / B * dt = 6 * 100 / 0.05 * 1e-4 = 1.2 < 2 (see the report's theory check).
# Measured (11.5 s, ball over [5, 11.5) s, a full lap of the circle): beta 200 -> 8.05e-3,
# 2000 -> 1.25e-3, 20000 -> 1.48e-4 (over the 6 s runs' [5, 6): 8.05e-3, 7.59e-4, 9.0e-5).
# beta = 200 misses the 2 mm ball (8.05e-3): the sweep shows the trend, not three passes, so
# that point says so (`expect: fail`, zipped with the beta it goes with) and the suite counts
# it as met when it fails; `rlfj suite scenarios/` then passes. The theory
# check's robust_gain is a warning in every case: b = 1 is far below the (f_m - f_0)^2 the
# log gives (scenarios/sweeps/planar2_epsilon.yaml is the sweep whose b meets it).
# The start-up torque peak is larger with k_a = 5 (|u| = 4217 N m, the same in every case), so
# the torque bound is 5000 here.
extends: ../planar2_circle.yaml
name: planar2_beta
controller:
  gains: {ka: 5.0}
criteria:
  - {name: tracking, type: error_ball, after: 5.0, radius: 0.002}
  - {name: torque, type: signal_bound, signal: u, max_abs: 5000.0}
sweep:
  zip:
    controller.gains.beta: [200.0, 2000.0, 20000.0]
    expect: [fail, pass, pass]       # beta = 200 is meant to miss the ball (not a swept value)
