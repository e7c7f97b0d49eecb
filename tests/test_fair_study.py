"""The fair study's procedure on a short run: picks made on the tuning seeds
only, the report on held-out seeds, the oracle and the new lane."""

import numpy as np
import pytest

from drake_deepmpc.config import replace
from drake_deepmpc.experiments import fair_study
from drake_deepmpc.experiments.config import load_config
from drake_deepmpc.experiments.fair_study import (
    Scenario,
    Task,
    format_picks,
    format_table,
    report,
    run_task,
    tune_gains,
    tune_structure,
)


@pytest.fixture(scope="module")
def config():
    config = load_config()
    controller = replace(
        config.controller,
        learning_authority=3.0,
        mpc=replace(config.controller.mpc, solver="daqp"),
        learning=replace(config.controller.learning, training_period=5),
    )
    return replace(config, steps=12, controller=controller)


@pytest.fixture
def small_grids(monkeypatch):
    monkeypatch.setattr(fair_study, "TUNING_SEEDS", (100,))
    monkeypatch.setattr(fair_study, "HELD_OUT_SEEDS", (0, 1))
    monkeypatch.setattr(fair_study, "TUNING_EPISODES", 2)
    grid = {"projection": ("paper", "l1"), "labels": ("disturbance",)}
    monkeypatch.setattr(fair_study, "DEEP_GRID", grid)
    monkeypatch.setattr(fair_study, "OBSERVER_GAINS", (1.0, 0.3))
    monkeypatch.setattr(fair_study, "DEEP_RATES", (0.5, 0.9))
    monkeypatch.setattr(fair_study, "HYBRID_RATES", (0.5,))
    monkeypatch.setattr(fair_study, "HYBRID_GAINS", (1.0, 0.3))


def test_stage_1_picks_the_least_score_of_the_declared_grid(config, small_grids):
    structure, scores = tune_structure(config)
    assert len(scores) == 2 and scores[structure] == min(scores.values())
    assert all(dict(option)["projection"] in ("paper", "l1") for option in scores)
    assert dict(structure)["labels"] == "disturbance"


def test_stage_2_and_the_report(config, small_grids):
    structure = (("labels", "disturbance"), ("projection", "l1"))
    scenario = Scenario("paper", episodes=2)
    picks = tune_gains({"paper": config}, [scenario], structure)["paper"]
    assert picks["observer"][1] in (1.0, 0.3) and picks["hybrid"][1] in (1.0, 0.3)
    assert dict(picks["hybrid"][0]) == dict(structure) | {"adaptation_rate": 0.5}
    assert dict(picks["deep"][0])["adaptation_rate"] in (0.5, 0.9)
    table = report({"paper": config}, [scenario], {"paper": picks})["paper"]
    assert set(table) == {"tube", "oracle", "observer", "deep", "hybrid"}
    for family, values in table.items():
        assert values.shape == (2, 2)  # held-out seeds × episodes
        if family in ("tube", "oracle", "observer"):  # nothing carried over
            np.testing.assert_array_equal(values[:, 0], values[:, 1])
    assert np.all(table["oracle"][:, -1] < table["tube"][:, -1])
    assert not np.array_equal(table["deep"][:, 0], table["deep"][:, 1])
    results = {"paper": (picks, table, 3.0)}
    assert "| paper (2) | 3.00 |" in format_table(results)
    assert "stage 2, paper: observer γ" in format_picks(structure, results)


def test_a_new_lane_mirrors_x0_and_carries_the_network(config):
    lane = Scenario("new lane", episodes=1, new_lane=True)
    learned = run_task(config, Task(lane, "deep", 0, (), 1.0, 1))
    fresh = run_task(config, Task(Scenario("x"), "deep", 0, (), 1.0, 1))
    observer = run_task(config, Task(lane, "observer", 0, (), 1.0, 1))
    assert len(learned) == len(observer) == 1
    assert learned != fresh  # another start, and a network learned before it
