# The paper's experiment (paper.yaml) with the learning options of the fair
# study (`python -m drake_deepmpc.experiments.fair_study`): the structure an
# earlier version's stage 1 picked on the paper task's tuning seeds and a replay
# buffer of 200 samples, which the study keeps fixed (DEEP_STRUCTURE), and
# θ = 0.9, its pick on the paper task's tuning seeds; held-out numbers in
# docs/observer.md. `python -m
# drake_deepmpc run deep_mpc_tuned.yaml --episodes 10` runs it. The paper's
# defaults (paper.yaml) are unchanged.
controller:
  # Algorithm 1 on the paper's plant with this preset's solver, daqp (what
  # `run deep_mpc_tuned.yaml --ua-max auto` computes; paper.yaml's sqp gives
  # 3.0701).
  learning_authority: 3.0721
  mpc:
    # The real-time iteration the study ran with.
    solver: daqp
    state_weights: [0.5, 2, 1, 0.5, 5]
    input_weights: [1.0, 1.0]
    terminal_weights: [100000.0, 100000.0, 100000.0, 100000.0, 100000.0]
  governor:
    tightening_center: origin
    replan_worker: thread
  learning:
    training_worker: thread
    transfer_delay: 1
    sgd_iterations: 200
    adaptation_rate: 0.9
    # Two episodes' samples (the study's DEEP_STRUCTURE).
    buffer_capacity: 200
    projection: l1
    labels: output
    training_target: joint
    handover: continuous
  observer:
    gain: 1.0
# Algorithm 1's M tube runs start from x_0 + U(-spread, spread).
authority_estimation:
  initial_state_spread: [0.1, 0.05, 0.1, 0.1, 0.2]
