"""``benchmarks/table1_report.py``: how the ladder's report reads a difference over seeds."""

import importlib.util
import json
from pathlib import Path

import pytest

SCRIPT = Path(__file__).parents[1] / "benchmarks" / "table1_report.py"
spec = importlib.util.spec_from_file_location("table1_report", SCRIPT)
report = importlib.util.module_from_spec(spec)
spec.loader.exec_module(report)


def test_welch_interval_is_the_t_interval_of_the_difference():
    # means 3 and 1, sample variances 1 and 1, n = 3 each: se sqrt(2/3), df 4, t 2.776
    low, high = report.welch_interval([2.0, 3.0, 4.0], [0.0, 1.0, 2.0])
    assert (low + high) / 2 == pytest.approx(2.0)
    assert (high - low) / 2 == pytest.approx(2.7764 * (2 / 3) ** 0.5, rel=1e-3)


def test_a_difference_is_read_only_where_every_interval_excludes_zero():
    assert report.reading((0.5, 2.0), (0.1, 3.0)) == "helps"
    assert report.reading((-2.0, -0.5), (-3.0, -0.1)) == "hurts"
    # the bootstrap alone above 0, Welch's interval across it: no evidence
    assert report.reading((0.5, 2.0), (-1.0, 3.0)) == "no evidence"
    # three seeds close together on each side: the bootstrap is narrow, Welch's is not
    text = report.against_real([10.0, 12.0, 30.0], [5.0, 6.0, 7.0])
    assert "Welch" in text and text.endswith("no evidence")
    assert report.against_real([10.0], [5.0, 6.0]) == ""  # one seed: nothing to read


def _run(seed: int, score: float) -> dict:
    rows = [{"step": step, "normalized_score": score, "return_mean": score} for step in (5, 10)]
    return {"seed": seed, "final_normalized_score": score, "evaluations": rows}


def test_the_ladder_report_averages_peers_over_the_steps_they_all_reached(tmp_path):
    results = tmp_path / "table1"
    (results / "peer").mkdir(parents=True)
    entry = {"paper": None, "curve": {"steps": [5, 10], "mean": [1.0, 2.0], "std": [0, 0]}}
    payload = {
        "config": {"train": {"steps": 10}},
        "variants": {
            "real": {**entry, "runs": [_run(0, 1.0), _run(1, 2.0)]},
            "real+imagined": {**entry, "runs": [_run(0, 3.0), _run(1, 4.0)]},
        },
    }
    (results / "state_reacher_easy_random_iql.json").write_text(json.dumps(payload))
    for seed, steps in ((0, (5, 10)), (1, (5,))):  # seed 1 still going
        curve = [{"step": step, "normalized_score": 1.0} for step in steps]
        peer = {
            "library": "d3rlpy",
            "algo": "iql",
            "steps": 10,
            "curve": curve,
            "final_normalized_score": 1.0,
            "late_mean": 1.0,
            "finished": seed == 0,
        }
        name = f"reacher-easy-random_iql_seed{seed}" + ("" if seed == 0 else ".partial")
        (results / "peer" / f"{name}.json").write_text(json.dumps(peer))
    out = tmp_path / "docs" / "results" / "ladder.md"
    out.parent.mkdir(parents=True)
    report.ladder_report(results, out)
    text = out.read_text()
    assert "| states | real+imagined | 2 |" in text and "Welch" in text
    # at a glance: one row per cell, the seed count where it is not 3, the paper's figures
    glance = next(line for line in text.splitlines() if line.startswith("| reacher-easy-random"))
    assert glance.startswith(
        "| reacher-easy-random | 1.5 +- 0.5 (2 seeds) | 3.5 +- 0.5 (2 seeds): +2.0, no evidence |"
    )
    assert glance.endswith("| 33.75, 70.45, 55.33 |")
    assert "| cheetah-run-mixed |  |" in text  # a cell not run: empty entries
    assert (tmp_path / "docs" / "images" / "table1_ladder_reacher_easy_random.png").is_file()
