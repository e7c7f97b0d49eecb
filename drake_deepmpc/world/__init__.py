"""What simulates the robot: the plant, its disturbance variants, actuator
effects and sensors, the set-point schedules and the MultibodyRobot diagram.
A controller system never imports this package; experiments and the closed
loop put the world and the controller together."""
