# The paper's experiment (paper.yaml) with the learning options the fair
# study picked: `python -m drake_deepmpc.experiments.fair_study` (stage 1 on
# the paper task's tuning seeds, stage 2's gains on the same seeds; held-out
# numbers in docs/observer.md). `python -m drake_deepmpc run deep_mpc_tuned.yaml
# --episodes 10` runs it. The paper's defaults (paper.yaml) are unchanged.
controller:
  # Algorithm 1 on the paper's plant with this preset's solver, daqp (what
  # `run deep_mpc_tuned.yaml --ua-max auto` computes; paper.yaml's sqp gives
  # 3.0701).
  learning_authority: 3.0721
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
