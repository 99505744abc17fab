# The epsilon half of the paper's claim, as a sweep: with a robust gain b that dominates the
# torque-loop uncertainty (the theorem's b >= max(1, (f_m - f_0)^2)), the error ball shrinks as
# the boundary layer epsilon narrows. `rlfj suite scenarios/sweeps/planar2_epsilon.yaml` runs
# the four cases; suite.md shows each error ball beside its epsilon, and each case's
# summary.json says in `theory` (robust_gain) whether b >= (f_m - f_0)^2 held, with f_m
# estimated from its log.
#
# Why these gains (the demo's show no epsilon effect: b = 1 is far below (f_m - f_0)^2, |s|
# never enters the boundary layer and k_a s does all the work):
# - b = 2000 on both joints: f_m, estimated from the logs, stays within |f_m| < 20 N m (19 N m
#   at start-up, about 17 N m on j1 along the circle), so (f_m - f_0)^2 < 400 <= b;
# - inside the boundary layer the robust term is the linear gain b/epsilon, and the sampled
#   torque loop at 10 kHz is stable while (b/epsilon + k_a) K_hat / B * T_c < 2, i.e.
#   b/epsilon + k_a < 10: epsilon = 2000, 1000, 400, 220 give b/epsilon = 1, 2, 5, 9.1;
# - k_a = 0.1, so that the robust term, not k_a, carries the torque loop; lambda = 2, so that
#   the torque error E = s / lambda (at low frequency) is large enough for the outer loop to feel
#   it (over the same b/epsilon = 1..9 the ball over [5, 6) fell by 1.5 % with the demo's
#   lambda = 50, by 14 % with lambda = 5).
# Measured (11.5 s, ball over [5, 11.5) s, a full lap): epsilon 2000 -> 1.91e-3, 1000 ->
# 1.60e-3, 400 -> 1.41e-3, 220 -> 1.35e-3; max (f_m - f_0)^2 from the logs 362 on j1 (at
# start-up), 11 on j2: robust_gain is ok in every case. max |u| 37 to 310 N m.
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
