import json

import numpy as np
import pytest

from drake_deepmpc.__main__ import main
from drake_deepmpc.checkpoint import network_state
from drake_deepmpc.config import replace
from drake_deepmpc.experiments import paper
from drake_deepmpc.experiments.config import load_config

_ARRAYS = ("K", "params", "trainer_params", "buffer_states", "buffer_labels")


@pytest.fixture(scope="module")
def episodes():
    """Two 25-sample episodes (a training round hands over new hidden
    layers within one), and Deep MPC's network in the context each
    of its episodes starts from (read as the Simulator gets it)."""
    starts = []
    simulate = paper.simulate

    def recording(loop, steps, context, **kwargs):
        if hasattr(loop.controller, "layer"):
            starts.append(network_state(loop.controller, context))
        return simulate(loop, steps, context, **kwargs)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(paper, "simulate", recording)
        runs = paper.run_episodes(
            replace(load_config(), steps=25),
            2,
            controllers=["tube", "deep", "observer"],
        )
    return runs, starts


def test_deep_mpc_starts_episode_two_from_episode_ones_network(episodes):
    runs, starts = episodes
    assert len(runs) == 2 and len(starts) == 2
    learned = runs[0]["deep"].network
    # Episode 1 did learn: K and the hidden layers moved from their start.
    assert np.linalg.norm(learned["K"]) > 0
    assert not np.array_equal(learned["params"], starts[0]["params"])
    np.testing.assert_array_equal(starts[0]["K"], 0.0)  # K_0 = 0 the first time
    for name in _ARRAYS:
        np.testing.assert_array_equal(starts[1][name], learned[name], err_msg=name)
    assert int(starts[1]["feature_version"]) == int(learned["feature_version"])
    # The learned K acts from episode 2's first sample.
    np.testing.assert_array_equal(runs[0]["deep"].log["learning_control"][0], 0.0)
    assert np.linalg.norm(runs[1]["deep"].log["learning_control"][0]) > 0


def test_tube_and_observer_episodes_are_the_same_run(episodes):
    runs, _ = episodes
    for name in ("tube", "observer"):
        first, second = runs[0][name], runs[1][name]
        np.testing.assert_array_equal(first.log.states, second.log.states)
        np.testing.assert_array_equal(
            first.log["control"], second.log["control"], err_msg=name
        )
        assert first.metrics["tracking_rms"] == second.metrics["tracking_rms"]
    deep = [r["deep"].log.states for r in runs]
    assert not np.array_equal(*deep)  # ...unlike Deep MPC's


def test_episode_results_name_each_episode(episodes):
    runs, _ = episodes
    assert list(paper.episode_results(runs[:1])) == ["tube", "deep", "observer"]
    results = paper.episode_results(runs)
    assert set(results) == {
        f"{name}_episode_{k}" for name in ("tube", "deep", "observer") for k in (1, 2)
    }
    assert results["deep_episode_2"] is runs[1]["deep"]


def test_run_episodes_refuses_zero_episodes():
    with pytest.raises(ValueError, match="episodes=0 is invalid"):
        paper.run_episodes(load_config(), 0)


def test_cli_writes_per_episode_metrics_and_logs(tmp_path, capsys):
    args = ["run", "--steps", "5", "--episodes", "2", "--out", str(tmp_path)]
    assert main([*args, "--quiet"]) == 0
    table = capsys.readouterr().out
    assert "deep_episode_2" in table
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    controllers = ("tube", "deep", "observer", "hybrid")
    names = [f"{n}_episode_{k}" for n in controllers for k in (1, 2)]
    assert sorted(metrics) == sorted(names)
    for name in names:
        assert np.load(tmp_path / f"{name}.npz")["states"].shape == (6, 5)
    tube = [metrics[f"tube_episode_{k}"]["tracking_rms"] for k in (1, 2)]
    assert tube[0] == tube[1]
    assert (tmp_path / "learning.png").stat().st_size > 0
