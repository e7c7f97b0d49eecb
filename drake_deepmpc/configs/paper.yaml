# The numerical experiment of §6 of Mishra, Gasparino & Chowdhary,
# "Algorithmic design and implementation considerations of deep MPC".
#
# The robot (eq. 18, drake_deepmpc/models/skid_steer.py), T and Algorithm 1's
# runs (drake_deepmpc/experiments/config.py) are at their defaults, which are
# the paper's. The controller's defaults are for a robot at its own rate
# (drake_deepmpc/config.py), so the paper's own choices are pinned here.
# `python -m drake_deepmpc config` prints every field with its value; copy
# that output to change any of them.
controller:
  learning_authority: 0.6  # u^a_max
  mpc:
    # The exact-Hessian SQP, condensed QPs by DAQP.
    solver: sqp
    state_weights: [0.5, 2, 1, 0.5, 5]  # Q
    input_weights: [1.0, 1.0]  # R
    terminal_weights: [100000.0, 100000.0, 100000.0, 100000.0, 100000.0]  # Q_f
  governor:
    tightening_center: origin
    replan_worker: thread
  learning:
    # eq. (16)'s ℓ2 ball of radius W̄.
    projection: paper
    # The paper's remote training thread, handing over one sample after T_k.
    training_worker: thread
    transfer_delay: 1
    sgd_iterations: 200
    # The paper's update law and hand-over.
    adaptation_rate: 0.5
    training_target: features
    handover: switch
# Algorithm 1's M tube runs start from x_0 + U(-spread, spread).
authority_estimation:
  initial_state_spread: [0.1, 0.05, 0.1, 0.1, 0.2]
