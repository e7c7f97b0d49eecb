import pytest

from drake_deepmpc.config import replace
from drake_deepmpc.experiments import observer_study
from drake_deepmpc.experiments.config import load_config
from drake_deepmpc.experiments.observer_study import (
    FAST,
    VARIANTS,
    Scenario,
    format_study,
    study,
)


@pytest.fixture(scope="module")
def short_study():
    config = load_config()
    estimation = replace(config.authority_estimation, trajectories=1, steps=10)
    config = replace(config, steps=8, authority_estimation=estimation)
    columns = (
        Scenario("paper"),
        Scenario("paper, episode 2", {}, 0.0, 2),
        Scenario("fast h", FAST),
    )
    return study(config, (0,), columns)


def test_repeated_episodes_change_only_deep_mpc(short_study):
    table, authority = short_study
    assert authority["paper"] == authority["paper, episode 2"]
    for label, name, _ in VARIANTS:
        once, again = table["paper"][label], table["paper, episode 2"][label]
        if name == "deep":
            assert once != again  # episode 2 starts from episode 1's network
        else:
            assert once == again


def test_each_scenario_gets_algorithm_1_on_its_plant(short_study):
    table, authority = short_study
    # The fast-varying h is larger, and so is the authority it needs.
    assert authority["fast h"] > authority["paper"]
    assert table["fast h"]["tube"] != table["paper"]["tube"]


def test_the_best_mean_of_each_column_is_bold():
    table = {
        "a": {label: [1.0 + i, 3.0 + i] for i, (label, _, _) in enumerate(VARIANTS)},
        "b": {label: [10.0 - i] for i, (label, _, _) in enumerate(VARIANTS)},
    }
    lines = format_study(table, {"a": 1.0, "b": 2.0}, (0, 1)).splitlines()
    rows = {line.split(" | ")[0][2:]: line for line in lines if line.startswith("| ")}
    assert "**2.0000 ± 1.0000**" in rows[VARIANTS[0][0]]
    assert "**5.0000 ± 0.0000**" in rows[VARIANTS[-1][0]]
    assert sum(line.count("**") for line in lines) == 4  # one bold cell a column


def test_scenarios_cover_the_issue():
    labels = [s.label for s in observer_study.scenarios(0.02, 4)]
    assert labels == [
        "paper",
        "noise σ = 2 % of X",
        "fast h",
        "jump of h",
        "fast h + noise 2 %",
        "paper, episode 4",
        "fast h, episode 4",
    ]
