"""The learning-authority sweep: the same results serially, on a process pool
and on a real Dask LocalCluster; the per-run authority report."""

import numpy as np
import pytest

from drake_deepmpc.__main__ import main
from drake_deepmpc.config import replace
from drake_deepmpc.experiments.config import load_config
from drake_deepmpc.experiments.sweep import (
    SweepPoint,
    default_executor,
    default_ua_grid,
    format_summary,
    run_point,
    sweep,
)
from tests.fixtures import local_dask_executor

STEPS = 15
UA_VALUES = (0.6, 3.0)
SEEDS = (0, 1)


@pytest.fixture(scope="module")
def config():
    config = load_config()
    controller = replace(
        config.controller,
        mpc=replace(config.controller.mpc, solver="clarabel"),
        learning=replace(
            config.controller.learning, training_period=10, sgd_iterations=20
        ),
    )
    estimation = replace(config.authority_estimation, trajectories=1, steps=STEPS)
    return replace(
        config, steps=STEPS, controller=controller, authority_estimation=estimation
    )


@pytest.fixture(scope="module")
def serial(config):
    return sweep(config, UA_VALUES, SEEDS, executor=None, progress=False)


def _numbers(result):
    return [{k: v for k, v in row.items() if k != "report"} for row in result.rows]


def test_grid_rows_and_report(serial):
    assert [(r["ua_max"], r["seed"]) for r in serial.rows] == [
        (0.6, 0),
        (0.6, 1),
        (3.0, 0),
        (3.0, 1),
    ]
    low = serial.rows[0]
    assert low["learning_starved"] == 1 and "learning is starved" in low["report"]
    high = serial.rows[2]
    assert high["learning_starved"] == 0
    assert high["deep_tracking_rms"] < low["deep_tracking_rms"]
    # Seeds change the initial state.
    assert serial.rows[0]["x0_0"] != serial.rows[1]["x0_0"]


def test_process_pool_gives_the_serial_results(config, serial):
    with default_executor(2) as executor:
        pooled = sweep(config, UA_VALUES, SEEDS, executor=executor, progress=False)
    assert _numbers(pooled) == _numbers(serial)


def test_dask_local_cluster_gives_the_serial_results(config, serial):
    with local_dask_executor() as executor:
        result = sweep(config, UA_VALUES, SEEDS, executor, progress=False)
    assert _numbers(result) == _numbers(serial)


def test_too_much_authority_is_reported_as_the_mpc_short_of_it(config):
    row = run_point(config, SweepPoint(9.5, 0))
    assert row["feasible"] == 0 and row["mpc_short_of_authority"] == 1
    assert "Lower the learning authority" in row["report"]
    assert np.isnan(row["deep_tracking_rms"])


def test_default_grid_spans_zero_to_near_u_max(robot):
    grid = default_ua_grid(robot, 3.07)
    assert grid[0] == 0.0 and 0.6 in grid and 3.07 in grid
    assert max(grid) == pytest.approx(9.0) and max(grid) < robot.u_max


def test_sweep_command_writes_csv_and_png(tmp_path, capsys):
    args = [
        "sweep",
        "--ua-values",
        "0.6",
        "--seeds",
        "1",
        "--steps",
        "8",
        "--jobs",
        "1",
        "--out",
        str(tmp_path),
        "--quiet",
    ]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "Algorithm 1" in out and "0.600" in out
    header = (tmp_path / "sweep.csv").read_text().splitlines()[0]
    assert header.startswith("projection,disturbance_scale,ua_max,seed,")
    assert (tmp_path / "sweep.png").stat().st_size > 0


def test_projection_and_disturbance_scale_axes(config):
    result = sweep(
        config,
        (3.0,),
        (0,),
        executor=None,
        progress=False,
        projections=("paper", "l1"),
        disturbance_scales=(1.0, 2.0),
    )
    keys = [(r["projection"], r["disturbance_scale"]) for r in result.rows]
    assert keys == [("l1", 1.0), ("l1", 2.0), ("paper", 1.0), ("paper", 2.0)]
    # Algorithm 1 sees the scaled plant: twice the disturbance, twice the need.
    assert result.algorithm1_ua_max[2.0] == pytest.approx(
        2 * result.algorithm1_ua_max[1.0], rel=0.2
    )
    by_key = dict(zip(keys, result.rows))
    # The ℓ1 ball lets u^a reach past eq. (16)'s W̄ = u^a_max / 2.
    assert by_key[("l1", 2.0)]["deep_ua_peak_ratio"] > 0.6
    assert by_key[("paper", 2.0)]["deep_ua_peak_ratio"] <= 0.56
    summary = format_summary(result, STEPS)
    assert "l1" in summary and "paper" in summary
