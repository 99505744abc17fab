# The 6-DOF arm of the stability benchmark: the shipped iiwa14 scenario with joint3 welded at
# zero (a 6-DOF arm, no redundancy: the six coordinates of the tool, no arm angle).
extends: ../../scenarios/iiwa14_waypoints_arm_angle.yaml
name: iiwa14_6dof
robot:
  locked: [joint3]
  initial:
    q: [0.0, 0.7, -1.5, 0.0, 0.94, 0.0]
task:
  augment: []
controller:
  nominal_stiffness: [8000.0, 8000.0, 5000.0, 3000.0, 2000.0, 2000.0]
