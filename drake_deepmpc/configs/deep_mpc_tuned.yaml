# The paper's experiment (paper.yaml) with the learning options of the fair
# study (`python -m drake_deepmpc.experiments.fair_study`): the structure an
# earlier version's stage 1 picked on the paper task's tuning seeds, which the
# study now keeps fixed (DEEP_STRUCTURE), and θ = 0.9, its pick on the paper
# task's tuning seeds; held-out numbers in docs/observer.md. `python -m
# drake_deepmpc run deep_mpc_tuned.yaml --episodes 10` runs it. The paper's
# defaults (paper.yaml) are unchanged.
controller:
  # Algorithm 1 on the paper's plant (what `run --ua-max auto` computes).
  learning_authority: 3.0701
  # The real-time iteration the study ran with.
  mpc: {solver: daqp}
  learning:
    adaptation_rate: 0.9
    projection: l1
    labels: output
    training_target: joint
    handover: continuous
  observer:
    gain: 1.0
