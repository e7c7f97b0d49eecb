"""The controller's LeafSystems, one per module, and the helpers they share:
what would run on the robot (the simulated world is in
:mod:`drake_deepmpc.world`)."""
