"""What simulates the robot: the plant and its disturbance-jump variant,
actuator effects, actuator dynamics (input delay and lag), sensors (noisy,
faulty), a set-point schedule, the MultibodyRobot diagram and the factory
that picks a loop's plant from an experiment's config
(``plants.make_plant``). A controller system never imports this package;
experiments and the closed loop put the world and the controller together."""
