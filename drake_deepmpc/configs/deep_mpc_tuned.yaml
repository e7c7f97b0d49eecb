# The paper's experiment (paper.yaml) with the learning options the fair
# study picked: `python -m drake_deepmpc.experiments.fair_study` (stage 1 on
# the paper task's tuning seeds, stage 2's gains on the same seeds; held-out
# numbers in docs/observer.md). `python -m drake_deepmpc run deep_mpc_tuned.yaml
# --episodes 10` runs it. Everything else is the paper's (paper.yaml).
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
    projection: l1
    labels: output
    training_target: joint
    handover: continuous
  observer:
    gain: 1.0
