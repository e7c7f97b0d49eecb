# The numerical experiment of §6 of Mishra, Gasparino & Chowdhary,
# "Algorithmic design and implementation considerations of deep MPC".
#
# Every field is at its default, and the defaults are the paper's values: the
# config dataclasses (drake_deepmpc/config.py for the controller,
# drake_deepmpc/models/skid_steer.py for the robot of eq. 18,
# drake_deepmpc/experiments/config.py for T and Algorithm 1's runs) are the one
# place those numbers live. `python -m drake_deepmpc config` prints every
# field with its value; copy that output to change any of them.
{}
