"""What simulates the robot: the plant and its disturbance-jump variant,
actuator effects, actuator dynamics (input delay and lag), sensors (noisy,
faulty), a set-point schedule, the MultibodyRobot and QuadrotorRobot
diagrams. A controller system never imports this package;
experiments and the closed loop put the world and the controller together."""
