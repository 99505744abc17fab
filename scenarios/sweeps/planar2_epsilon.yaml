# The epsilon half of the paper's claim, as a sweep: with a robust gain b that dominates the
# torque-loop uncertainty (the theorem's b >= max(1, (f_m - f_0)^2)), the error ball shrinks as
# the boundary layer epsilon narrows. `rlfj suite scenarios/sweeps/planar2_epsilon.yaml` runs
# the four cases; suite.md shows each error ball beside its epsilon, and each case's
# summary.json says in `theory` (robust_gain) whether b >= (f_m - f_0)^2 held, with f_m
# estimated from its log.
#
# Why these gains (the demo's show no epsilon effect: b = 1 is far below (f_m - f_0)^2, |s|
# never enters the boundary layer and k_a s does all the work):
# - b = 2000 on both joints: f_m, estimated from the logs, stays within |f_m| < 20 N m (its
#   start-up peak, about 17 N m on j1 along the circle), so (f_m - f_0)^2 < 400 <= b;
# - inside the boundary layer the robust term is the linear gain b/epsilon, and the sampled
#   torque loop at 10 kHz is stable while (b/epsilon + k_a) K_hat / B * T_c < 2, i.e.
#   b/epsilon + k_a < 10: epsilon = 2000, 1000, 400, 220 give b/epsilon = 1, 2, 5, 9.1;
# - k_a = 0.1, so that the robust term, not k_a, carries the torque loop; lambda = 2, so that
#   the torque error E = s / lambda (at low frequency) is large enough for the outer loop to feel
#   it (with the demo's lambda = 50 the ball falls by only 14 % over the same b/epsilon).
# Measured (11.5 s, ball over t >= 5 s, a full lap): see README.md (Suites).
extends: ../planar2_circle.yaml
name: planar2_epsilon
controller:
  gains: {ka: 0.1, lambda: 2.0, b: 2000.0}
criteria:
  - {name: tracking, type: error_ball, after: 5.0, radius: 0.002}
  - {name: torque, type: signal_bound, signal: u, max_abs: 1000.0}
sweep:
  grid:
    controller.gains.epsilon: [2000.0, 1000.0, 400.0, 220.0]
