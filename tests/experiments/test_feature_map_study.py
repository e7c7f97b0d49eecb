import numpy as np

from drake_deepmpc.experiments import feature_map_study
from drake_deepmpc.experiments.feature_map_study import ROWS, study, study_config


def test_the_study_runs_each_network_over_episodes(capsys):
    config = study_config(steps=31)  # a round at T_1 = 20, handed over at 30
    assert config.model.disturbance_sine_amplitude == 1.5
    assert config.controller.learning.projection == "l1"
    table = study(config, (0,), 2)
    assert set(table) == {label for label, _, _ in ROWS}
    observer, mlp, mlp_joint, fourier, _ = (rms for rms, _, _ in table.values())
    assert table["observer γ=1"][1:] == (0.0, 0)  # no training rounds
    assert observer.shape == (1, 2) and observer[0, 0] == observer[0, 1]
    assert mlp[0, 0] != mlp[0, 1]  # episode 2 starts from episode 1's network
    assert not np.allclose(fourier, mlp) and not np.allclose(mlp_joint, mlp)


def test_the_command_prints_the_table_and_its_wall_time(capsys):
    args = ["--seeds", "1", "--episodes", "1", "--steps", "5", "--jobs", "1"]
    assert feature_map_study.main(args) == 0
    out = capsys.readouterr().out
    assert "| Deep MPC, Fourier features |" in out and "wall time" in out
