# The paper's claim, as a sweep: the tracking error ball shrinks as the adaptation gains beta
# grow. `rlfj suite scenarios/sweeps/planar2_beta.yaml` runs the three cases; suite.md shows
# the error ball of each beside its beta.
extends: ../planar2_circle.yaml
name: planar2_beta
sweep:
  grid:
    controller.gains.beta: [200.0, 2000.0, 5000.0]
