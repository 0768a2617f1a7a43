"""The spec keys `order` and a grid's own `seeds`: the trials' order, their count, and bad values refused."""

import json

import pytest

from torchrl_safe.cli import main
from torchrl_safe.studies import StudySpec

from conftest import one_line_error

BASE = {"env": "SafetySwimmerVelocity-v1", "total_steps": 400, "steps_per_epoch": 200}
# three algorithms with two seeds, two of them with five (the shape of the OmniSafe table's study)
SPEC = {"base": BASE, "grid": [{"algo": ["ppo", "ppo_lag"], "seeds": [0, 5, 10, 15, 20]}, {"algo": ["cpo"]}],
        "seeds": [0, 5]}


def _names(spec):
    return [(t.values["algo"], t.seed) for t in spec.trials()]


def test_seeds_first_runs_one_seed_of_every_point_before_a_second_of_any():
    spec = StudySpec.from_dict({**SPEC, "order": "seeds_first"}, name="s")
    assert _names(spec) == [("ppo", 0), ("ppo_lag", 0), ("cpo", 0), ("ppo", 5), ("ppo_lag", 5), ("cpo", 5),
                            ("ppo", 10), ("ppo_lag", 10), ("ppo", 15), ("ppo_lag", 15), ("ppo", 20),
                            ("ppo_lag", 20)]
    assert spec.num_trials == len(spec.trials()) == 12
    assert [t.name for t in spec.trials()][:2] == ["algo=ppo,seed=0", "algo=ppo_lag,seed=0"]


def test_points_first_is_the_default_and_a_grids_seeds_replace_the_specs():
    spec = StudySpec.from_dict(SPEC, name="s")
    assert spec.order == "points_first"
    assert _names(spec) == [*((a, s) for a in ("ppo", "ppo_lag") for s in (0, 5, 10, 15, 20)), ("cpo", 0), ("cpo", 5)]
    assert spec.num_trials == 12


def test_order_and_grid_seeds_survive_to_dict():
    spec = StudySpec.from_dict({**SPEC, "order": "seeds_first"}, name="s")
    data = spec.to_dict()
    assert data["order"] == "seeds_first" and data["grid"][0]["seeds"] == [0, 5, 10, 15, 20]
    assert "seeds" not in data["grid"][1]
    again = StudySpec.from_dict(data)
    assert again.trials() == spec.trials() and again.to_dict() == data
    # a spec of the default order writes no `order` (study.json of older studies reads the same)
    assert "order" not in StudySpec.from_dict(SPEC, name="s").to_dict()


@pytest.mark.parametrize("spec, said", [
    ({**SPEC, "order": "random"}, "order must be one of points_first, seeds_first, got 'random'"),
    ({"base": BASE, "grid": [{"algo": ["ppo"], "seeds": [1, 1]}]}, "grid.seeds must be distinct integers"),
    ({"base": BASE, "grid": [{"algo": ["ppo"], "seeds": []}]}, "grid.seeds is an empty list"),
    ({"base": BASE, "grid": [{"seeds": [1]}]}, "grid has an empty mapping"),
])
def test_bad_order_or_grid_seeds_are_refused(tmp_path, capsys, spec, said):
    with pytest.raises(ValueError, match=said):
        StudySpec.from_dict(spec, name="s")
    path = tmp_path / "spec.json"
    path.write_text(json.dumps(spec))
    one_line_error(capsys, main(["sweep", str(path), "--out", str(tmp_path / "out")]), said)
    assert not (tmp_path / "out").exists()


def test_shipped_benchmark_specs_run_one_seed_of_every_algorithm_first():
    from pathlib import Path

    from torchrl_safe.studies import load_spec
    from torchrl_safe.studies.omnisafe_table2 import RECIPES

    root = Path(__file__).resolve().parents[2] / "studies"
    trials = load_spec(root / "omnisafe_table2_pointgoal1.yaml").trials()
    algos = [t.config.algo for t in trials]
    assert [t.seed for t in trials] == [0] * 16 + [5] * 16 + [10] * 3 + [15] * 3 + [20] * 3
    assert sorted(algos[:16]) == sorted(RECIPES.values()) and algos[16:32] == algos[:16]
    assert algos[32:] == ["ppo", "ppo_lag", "cpo"] * 3
    assert {(t.config.env, t.config.total_steps, t.config.cost_limit) for t in trials} == {
        ("SafetyPointGoal1-v0", 10_000_000, 25.0)}
    simmer = next(t.config for t in trials if t.config.algo == "ppo_simmer")
    assert (simmer.simmer_controller, simmer.simmer_initial_budget, simmer.update_iters) == ("omnisafe", 25.0, 80)
    first = load_spec(root / "safety_first_steps_per_epoch.yaml").trials()
    assert [(t.config.algo, t.config.steps_per_epoch, t.seed) for t in first[:4]] == [
        ("ppo_lag", 1024, 0), ("ppo_lag", 20000, 0), ("trpo_lag", 1024, 0), ("trpo_lag", 20000, 0)]
    assert {(t.config.env, t.config.cost_limit) for t in first} == {("SafetyCarGoal2-v0", 100.0)}
    assert min(t.config.total_steps for t in first) >= 5_000_000
