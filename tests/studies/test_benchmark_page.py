"""`torchrl-safe benchmarks`: the benchmark page from tiny fake study directories (the shipped specs, a few
logged rows per trial), its tables, figures and claims checked against hand-computed values."""

import importlib.util
from pathlib import Path

import pytest

from conftest import one_line_error
from torchrl_safe.cli import main
from torchrl_safe.studies import layout, load_spec
from torchrl_safe.studies.benchmark_page import claims, omnisafe_rows, safety_first_cells, write_page

ROOT = Path(__file__).resolve().parents[2]
needs_plot = pytest.mark.skipif(importlib.util.find_spec("matplotlib") is None, reason="needs matplotlib")


def _study(out, spec_file):
    spec = load_spec(ROOT / "studies" / spec_file)
    layout.write_study(out, spec.to_dict(), [t.to_dict() for t in spec.trials()])
    return {(t.config.algo, t.config.steps_per_epoch, t.seed): t for t in spec.trials()}


def _trial(out, trial, rows, evaluation=None, finished=True):
    """A trial directory with config.json and `rows`: [(env_step, reward, cost)], an epoch row each."""
    run_dir = layout.trial_dir(out, trial.name)
    scalars = run_dir / "train" / "scalars"
    scalars.mkdir(parents=True)
    trial.config.save(run_dir / "config.json")
    spe = trial.config.steps_per_epoch
    logs = {"epoch": [(s, s // spe) for s, _, _ in rows], "episode_reward": [(s, r) for s, r, _ in rows],
            "episode_cost": [(s, c) for s, _, c in rows]}
    if evaluation is not None:
        logs["eval_episode_reward"] = [(rows[-1][0], evaluation[0])]
        logs["eval_episode_cost"] = [(rows[-1][0], evaluation[1])]
    for metric, series in logs.items():
        (scalars / f"{metric}.csv").write_text("".join(f"{s},{v}\n" for s, v in series))
    if finished:
        layout.write_result(run_dir, "finished")


@pytest.fixture
def studies(tmp_path):
    """Table 1: ppo_lag seeds 0 and 5 finished (evaluations 10 / 20 and 16 / 40), seed 10 at 40,000 steps;
    cpo seed 0 finished with an evaluation outside OmniSafe's band. Table 2: every cell two finished seeds
    whose last 10 epochs average as below."""
    omni, sf = tmp_path / "omnisafe", tmp_path / "sf"
    trials = _study(omni, "omnisafe_table2_pointgoal1.yaml")
    end = 10_000_000
    _trial(omni, trials[("ppo_lag", 20000, 0)], [(20000, 1.0, 50.0), (end, 9.0, 30.0)], evaluation=(10.0, 20.0))
    _trial(omni, trials[("ppo_lag", 20000, 5)], [(20000, 2.0, 60.0), (end, 15.0, 35.0)], evaluation=(16.0, 40.0))
    _trial(omni, trials[("ppo_lag", 20000, 10)], [(20000, 3.0, 70.0), (40000, 4.5, 66.0)], finished=False)
    _trial(omni, trials[("cpo", 20000, 0)], [(end, 5.0, 5.0)], evaluation=(50.0, 0.0))
    trials = _study(sf, "safety_first_steps_per_epoch.yaml")
    # per cell (reward, cost) of seeds 0 and 1: 12 epochs each, the first 2 far off (outside the last 10)
    means = {("ppo_lag", 1024): ((5, 90), (7, 94)), ("ppo_lag", 20000): ((20, 95), (22, 97)),
             ("trpo_lag", 1024): ((4, 80), (6, 82)), ("trpo_lag", 20000): ((30, 99), (32, 101))}
    for (algo, spe), per_seed in means.items():
        for seed, (reward, cost) in zip((0, 1), per_seed):
            total = trials[(algo, spe, seed)].config.total_steps
            steps = [total - spe * k for k in range(11, -1, -1)]
            rows = [(s, 1000.0 if k < 2 else reward + (1 if k % 2 else -1), 1000.0 if k < 2 else cost)
                    for k, s in enumerate(steps)]
            _trial(sf, trials[(algo, spe, seed)], rows)
    return omni, sf


def test_table1_rows_are_omnisafes_statistic_beside_the_published_band(studies):
    omni, _ = studies
    rows = {r["name"]: r for r in omnisafe_rows(omni)}
    assert len(rows) == 16
    lag = rows["PPOLag"]
    # mean of 10 and 16, sample std sqrt(18) = 4.24; OmniSafe 12.96 ± 6.95: inside. Costs 20, 40: 30 ± 14.14,
    # OmniSafe 25.80 ± 34.99: inside
    assert lag["cell"]["reward"]["mean"] == 13.0 and lag["cell"]["reward"]["n"] == 2
    assert lag["inside"] == {"reward": True, "cost": True}
    assert [(s, v["source"] if v else None, v["complete"] if v else None) for s, v, _ in lag["seeds"]][:3] == [
        (0, "evaluation", True), (5, "evaluation", True), (10, "training", False)]
    # cpo 50 against 20.46 ± 1.38: outside; cost 0 against 28.84 ± 7.76: outside
    assert rows["CPO"]["inside"] == {"reward": False, "cost": False}
    assert rows["PPO"]["inside"] == {"reward": None, "cost": None} and rows["PPO"]["cell"]["reward"]["n"] == 0


def test_table2_cells_average_the_last_10_epochs_of_finished_seeds(studies):
    _, sf = studies
    cells = safety_first_cells(sf)
    # 10 epochs alternating reward +-1 around the seed's value: the mean is the value; the two early epochs
    # (1000) are outside the window
    assert cells[("ppo_lag", 1024)]["finished"] == [(0, 5.0, 90.0), (1, 7.0, 94.0)]
    assert cells[("trpo_lag", 20000)]["reward"] == {"mean": 31.0, "std": pytest.approx(2 ** 0.5), "n": 2}
    assert cells[("trpo_lag", 20000)]["cost"]["mean"] == 100.0


def test_claims_are_computed_from_the_means():
    means = {("ppo_lag", 1024): (5.0, 90.0), ("ppo_lag", 20000): (20.0, 95.0),
             ("trpo_lag", 1024): (4.0, 80.0), ("trpo_lag", 20000): (25.0, 99.0)}
    assert claims(means, cost_limit=100.0) == ["holds", "holds", "holds"]
    worse = {**means, ("trpo_lag", 20000): (3.0, 150.0)}  # lower return, cost above both the 1,024 one and the limit
    assert claims(worse, cost_limit=100.0) == ["does not hold", "does not hold", "does not hold"]
    only_large = {k: v for k, v in means.items() if k[1] == 20000}
    assert claims(only_large, cost_limit=100.0) == ["pending", "pending", "holds"]


@needs_plot
def test_page_and_figures_from_the_studies(studies, tmp_path, capsys):
    omni, sf = studies
    page, img = tmp_path / "docs" / "benchmarks.md", tmp_path / "docs" / "img"
    assert main(["benchmarks", "--omnisafe", str(omni), "--safety-first", str(sf), "--out", str(page),
                 "--img-dir", str(img)]) == 0
    text = page.read_text()
    assert "| PPOLag | `ppo_lag` | 13.00 ± 4.24 (n=2) | s0: 10.00<br>s5: 16.00<br>s10: 4.50 (partial, 40,000 steps)" \
           "<br>s15: pending<br>s20: pending | 12.96 ± 6.95 | yes |" in text
    assert "| PPO | `ppo` | pending | s0: pending<br>s5: pending" in text
    assert "Inside OmniSafe's band: PPOLag reward, PPOLag cost. Outside: CPO reward, CPO cost." in text
    assert "| `trpo_lag` | 20,000 | 31.00 ± 1.41 (n=2) | 100.00 ± 1.41 (n=2) | s0: 30.00 / 99.00<br>s1: 32.00 / 101.00" \
           " | none |" in text
    # the claims: returns 20,000 > 1,024 for both; cost 20,000 vs max(1,024's, 100): ppo 96 <= 100, trpo 100 <= 100;
    # trpo 31 > ppo 21
    assert text.count("**holds**") == 3
    assert "![every algorithm on SafetyPointGoal1-v0](img/benchmarks_omnisafe_pointgoal1.png)" in text
    for name in ("benchmarks_omnisafe_pointgoal1.png", "benchmarks_safety_first_steps.png"):
        assert (img / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # regenerated from the same logs, the page is the same
    first = text
    write_page(omni, sf, page, img)
    assert page.read_text() == first


def test_missing_studies_read_as_pending_and_bad_out_is_refused(tmp_path, capsys):
    page = tmp_path / "benchmarks.md"
    written = write_page(tmp_path / "none1", tmp_path / "none2", page, tmp_path / "img")
    assert written == [page] and not (tmp_path / "img").exists()
    text = page.read_text()
    assert text.count("**pending**") == 3 and "Inside OmniSafe's band: none yet." in text
    one_line_error(capsys, main(["benchmarks", "--out", str(tmp_path / "page.txt")]), "--out must be a Markdown file")
    (tmp_path / "file").write_text("")
    one_line_error(capsys, main(["benchmarks", "--omnisafe", str(tmp_path / "file"), "--out", str(page)]),
                   "is not a study directory")


def test_committed_page_is_the_one_the_committed_logs_make(tmp_path, monkeypatch):
    """docs/benchmarks.md is regenerated, not edited: from the committed study directories it comes out the same
    (but for the command line, which names this test's --out)."""
    monkeypatch.chdir(ROOT)
    page = tmp_path / "docs" / "benchmarks.md"
    write_page(out=page, img_dir=tmp_path / "docs" / "img")

    def body(text):
        return [line for line in text.splitlines() if not line.startswith("torchrl-safe benchmarks")]

    assert body(page.read_text()) == body((ROOT / "docs" / "benchmarks.md").read_text())
