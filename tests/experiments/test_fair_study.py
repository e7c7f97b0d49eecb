"""The fair study's procedure on a short run: equal budgets, picks made on
the tuning seeds only (the held-out runs made to fail change nothing), the
report on held-out seeds, the estimator's columns, the new lane's network
and a Dask cluster."""

import numpy as np
import pytest

from drake_deepmpc.config import replace
from drake_deepmpc.experiments import fair_study
from drake_deepmpc.experiments.config import load_config
from drake_deepmpc.experiments.fair_study import (
    Scenario,
    Task,
    candidates,
    format_picks,
    format_table,
    report,
    run_task,
    tune,
)
from tests.fixtures import local_dask_executor

NOISY = Scenario("noise 3 % + EKF", noise_fraction=0.03, episodes=2, estimator=True)
PAPER = Scenario("paper", episodes=2)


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
    monkeypatch.setattr(fair_study, "PROCESS_FRACTIONS", (0.01, 0.1))
    gains = {
        False: {
            "observer": [(None, 1.0), (None, 0.3)],
            "deep": [(0.5, None), (0.9, None)],
            "hybrid": [(0.5, 1.0), (0.5, 0.3)],
        },
        True: {
            "observer": [(None, 0.3)],
            "deep": [(0.5, None)],
            "hybrid": [(0.5, 0.3)],
        },
    }
    monkeypatch.setattr(fair_study, "GAINS", gains)


def test_every_family_has_the_same_budget():
    for estimator in (False, True):
        sizes = {
            f: len(candidates(f, estimator)) for f in ("observer", "deep", "hybrid")
        }
        assert set(sizes.values()) == {fair_study.GRID_SIZE}, (estimator, sizes)
    labels = [s.label for s in fair_study.SCENARIOS]
    for fraction in (1, 3, 5, 10):
        assert f"noise {fraction} %" in labels and f"noise {fraction} % + EKF" in labels
    # The hybrid's k-th candidate: Deep MPC's k-th θ, the observer's k-th γ.
    for grid in fair_study.GAINS.values():
        rates = sorted(rate for rate, _ in grid["deep"])
        gains = sorted(gain for _, gain in grid["observer"])
        assert grid["hybrid"] == list(zip(rates, gains))
    held_out = set(fair_study.HELD_OUT_SEEDS)
    assert len(held_out) == 5
    assert not held_out & set(fair_study.TUNING_SEEDS + fair_study.DEVELOPMENT_SEEDS)


def test_deep_structure_is_the_tuned_presets():
    learning = load_config("deep_mpc_tuned.yaml").controller.learning
    for name, value in fair_study.DEEP_STRUCTURE:
        assert getattr(learning, name) == value, name


def test_the_picks_are_the_least_scores_and_ignore_held_out_runs(
    config, small_grids, monkeypatch
):
    config_of = {"paper": config, NOISY.label: config}
    picks, scores = tune(config_of, [PAPER, NOISY])
    assert len(scores) == 6 + 2 * 5  # the paper: 3 families × 2; noisy: 5 × 2
    for (label, family, _), score in scores.items():
        assert scores[(label, family, picks[label][family])] <= score
    assert picks[NOISY.label]["tube"][2] in (0.01, 0.1)
    assert picks["paper"]["tube"] == ((), 1.0, 0.0)  # nothing to tune

    def fail_on_held_out(config, task):
        if task.seed in fair_study.HELD_OUT_SEEDS:
            raise AssertionError(f"tuning ran held-out seed {task.seed}")
        return run_task(config, task)

    monkeypatch.setattr(fair_study, "run_task", fail_on_held_out)
    again, _ = tune(config_of, [PAPER, NOISY])
    assert again == picks
    with pytest.raises(AssertionError, match="held-out seed"):
        report(config_of, [PAPER], picks)


def test_the_report_and_its_table(config, small_grids):
    picks, _ = tune({"paper": config}, [PAPER])
    table = report({"paper": config}, [PAPER], picks)["paper"]
    assert set(table) == set(fair_study.FAMILIES)
    for family, values in table.items():
        assert values.shape == (2, 2)  # held-out seeds × episodes
        if family in ("tube", "oracle", "observer"):  # nothing carried over
            np.testing.assert_array_equal(values[:, 0], values[:, 1])
    assert np.all(table["oracle"][:, -1] < table["tube"][:, -1])
    assert not np.array_equal(table["deep"][:, 0], table["deep"][:, 1])
    results = {"paper": (picks["paper"], table, 3.0)}
    assert "| paper (2) | 3.00 |" in format_table(results)
    assert "paper: observer γ" in format_picks(results)


def test_an_estimator_column_runs_the_ekf_with_the_tasks_q(config):
    raw = Scenario("noise 3 %", noise_fraction=0.03)
    tasks = [
        Task(raw, "observer", 0, (), 0.3, 1),
        Task(NOISY, "observer", 0, (), 0.3, 1, 0.01),
        Task(NOISY, "observer", 0, (), 0.3, 1, 0.1),
    ]
    results = [run_task(config, task)[0] for task in tasks]
    assert len(set(results)) == 3


def test_a_new_lane_carries_the_network(config):
    lane = Scenario("new lane", episodes=1, new_lane=True)
    learned = run_task(config, Task(lane, "deep", 0, (), 1.0, 1))
    fresh = run_task(config, Task(lane, "deep", 0, (), 1.0, 0))  # no episode before
    assert len(learned) == len(fresh) == 1
    assert learned != fresh  # the same mirrored start: only the network differs
    observer = run_task(config, Task(lane, "observer", 0, (), 1.0, 1))
    assert observer == run_task(config, Task(lane, "observer", 0, (), 1.0, 0))


def test_a_dask_cluster_gives_the_serial_picks_and_report(config, small_grids):
    config_of = {"paper": config}
    picks, scores = tune(config_of, [PAPER])
    table = report(config_of, [PAPER], picks)
    with local_dask_executor() as executor:
        on_dask, dask_scores = tune(config_of, [PAPER], executor)
        dask_table = report(config_of, [PAPER], on_dask, executor)
    assert on_dask == picks and dask_scores == scores
    for family, values in table["paper"].items():
        np.testing.assert_array_equal(dask_table["paper"][family], values)
