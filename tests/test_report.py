"""lerobot-spil-report: Table I row from lerobot-eval's eval_info.json, and clear errors for bad files.
(The console script itself runs on a real lerobot-eval output in test_calvin_eval.py.)"""

import json
from pathlib import Path

import numpy as np
import pytest

from lerobot_spil.envs.calvin.report import chain_lengths_from_eval_info, chain_results, main, table_row


def write_eval_info(path: Path, *groups: list[float]) -> Path:
    """An eval_info.json in lerobot-eval's layout with one per_task entry per group of sum_rewards."""
    path.mkdir(parents=True, exist_ok=True)
    per_task = [
        {
            "task_group": "lh_mtlc",
            "task_id": i,
            "metrics": {
                "sum_rewards": list(g),
                "max_rewards": [min(1.0, x) for x in g],
                "successes": [x == 5 for x in g],
                "video_paths": [],
            },
        }
        for i, g in enumerate(groups)
    ]
    all_r = [x for g in groups for x in g]
    info = {
        "per_task": per_task,
        "per_group": {},
        "overall": {"avg_sum_reward": float(np.mean(all_r)), "n_episodes": len(all_r)},
    }
    (path / "eval_info.json").write_text(json.dumps(info))
    return path


def test_rates_and_average_length(tmp_path):
    d = write_eval_info(tmp_path / "run", [0, 1, 2, 5], [3, 1])
    lengths = chain_lengths_from_eval_info(d)
    assert lengths.tolist() == [0, 1, 2, 5, 3, 1]
    r = chain_results(lengths)
    assert r.n_chains == 6
    np.testing.assert_allclose(r.success_rates, [5 / 6, 3 / 6, 2 / 6, 1 / 6, 1 / 6])
    assert r.avg_len == pytest.approx(12 / 6)
    # avg length = sum of the 1..5 success rates (CALVIN's identity)
    assert r.avg_len == pytest.approx(sum(r.success_rates))


def test_several_runs_mean_and_std(tmp_path):
    a = chain_results(chain_lengths_from_eval_info(write_eval_info(tmp_path / "a", [1, 1, 0, 0])))
    b = chain_results(chain_lengths_from_eval_info(write_eval_info(tmp_path / "b", [2, 2, 1, 1])))
    row = table_row([a, b], "SPIL", "D → D")
    assert row["success_rate_mean"][0] == pytest.approx(0.75) and row["success_rate_std"][0] == pytest.approx(0.25)
    assert row["cells"][0] == "75.0% (25.0)" and row["cells"][-1] == "1.00 (0.50)"
    assert row["markdown"].splitlines()[2].startswith("| SPIL | D → D | 75.0% (25.0) | 25.0% (25.0) | 0.0% (0.0)")


def test_main_prints_and_writes(tmp_path, capsys):
    d = write_eval_info(tmp_path / "run", [5, 4, 0, 2])
    assert main([str(d), "--method", "tiny"]) == 0
    out = capsys.readouterr().out
    assert "| Method | Train → Test | 1 | 2 | 3 | 4 | 5 | Avg. Len. |" in out
    assert "| tiny | D → D | 75.0% | 75.0% | 50.0% | 50.0% | 25.0% | 2.75 |" in out
    saved = json.loads((d / "calvin_report.json").read_text())
    assert saved["avg_len_mean"] == pytest.approx(2.75) and saved["n_chains"] == [4]
    assert (d / "calvin_report.md").read_text() == saved["markdown"]


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (None, "eval_info.json does not exist"),
        ("{oops", "not valid JSON"),
        (json.dumps({"overall": {}}), "expected a non-empty 'per_task' list"),
        (json.dumps({"per_task": [{"metrics": {}}]}), r"per_task\[0\] has no 'metrics.sum_rewards' list"),
        (
            json.dumps({"per_task": [{"metrics": {"sum_rewards": [0.5, 7]}}]}),
            r"values \[0.5, 7.0\] are not chain lengths 0..5",
        ),
    ],
)
def test_bad_eval_info(tmp_path, capsys, content, message):
    d = tmp_path / "run"
    d.mkdir()
    if content is not None:
        (d / "eval_info.json").write_text(content)
    assert main([str(d)]) == 2
    err = capsys.readouterr().err
    assert "lerobot-spil-report: error:" in err and str(d) in err
    assert __import__("re").search(message, err), err
    assert not (d / "calvin_report.json").exists()  # nothing half-written


def test_single_task_evaluations(tmp_path, capsys):
    def single(path, task, rewards):
        path.mkdir()
        entry = {"task_group": task, "task_id": 0, "metrics": {"sum_rewards": rewards}}
        (path / "eval_info.json").write_text(json.dumps({"per_task": [entry]}))
        return str(path)

    a, b = single(tmp_path / "a", "open_drawer", [1, 0, 1, 1]), single(tmp_path / "b", "stack_block", [0, 0])
    assert main([a, b, "--single-task", "--out", str(tmp_path / "rep")]) == 0
    out = capsys.readouterr().out
    assert "| open_drawer | 4 | 75.0% |" in out and "| stack_block | 2 | 0.0% |" in out
    # the chain row refuses single-task results, and --single-task refuses chains
    assert main([a]) == 2
    assert "single-task evaluations, not LH-MTLC chains" in capsys.readouterr().err
    chains = write_eval_info(tmp_path / "chains", [2, 3])
    assert main([str(chains), "--single-task"]) == 2
    assert "an LH-MTLC evaluation" in capsys.readouterr().err


def test_block_of_rows_each_over_its_own_runs(tmp_path, capsys):
    spil = [write_eval_info(tmp_path / f"spil{i}", g) for i, g in enumerate(([5, 5, 0, 0], [1, 1, 1, 1]))]
    hulc = write_eval_info(tmp_path / "hulc", [0, 0, 0, 2])
    out = tmp_path / "table"
    rc = main(["--row", f"SPIL={spil[0]},{spil[1]}", "--row", f"HULC={hulc}", "--split", "D -> D", "--out", str(out)])
    assert rc == 0
    report = json.loads((out / "calvin_report.json").read_text())
    spil_row, hulc_row = report["rows"]
    assert spil_row["method"] == "SPIL" and spil_row["n_runs"] == 2
    assert spil_row["avg_len_mean"] == pytest.approx((2.5 + 1.0) / 2)
    assert spil_row["avg_len_std"] == pytest.approx(0.75)
    assert hulc_row["n_runs"] == 1 and hulc_row["avg_len_mean"] == pytest.approx(0.5)
    md = (out / "calvin_report.md").read_text().splitlines()
    assert md[2].startswith("| SPIL | D -> D | 75.0% (25.0) |") and md[2].endswith("| 1.75 (0.75) |")
    assert md[3].startswith("| HULC | D -> D | 25.0% |")
    assert "| SPIL |" in capsys.readouterr().out


@pytest.mark.parametrize("spec", ["SPIL", "=a", "SPIL="])
def test_bad_row_spec_is_a_clear_error(tmp_path, spec, capsys):
    assert main(["--row", spec, "--out", str(tmp_path)]) == 2
    assert "METHOD=DIR" in capsys.readouterr().err


def test_subtask_success_counts_each_task_up_to_the_first_failure():
    from lerobot_spil.envs.calvin.chains import Chain
    from lerobot_spil.envs.calvin.report import subtask_success, subtask_table

    a = Chain({}, ("open_drawer", "turn_on_led", "move_slider_left", "lift_red_block_table", "stack_block"))
    b = Chain({}, ("turn_on_led", "close_drawer", "move_slider_right", "turn_off_led", "push_into_drawer"))
    # episodes 0, 1, 2, 3 play chains a, b, a, b
    got = subtask_success(np.array([2, 5, 0, 1]), [a, b])
    assert got["open_drawer"] == (1, 2)  # done in episode 0, failed in episode 2
    assert got["turn_on_led"] == (1 + 2, 1 + 2)  # a's 2nd task once (ep 0), b's 1st task twice (eps 1, 3)
    assert got["move_slider_left"] == (0, 1)  # asked once (ep 0, after 2 done), never reached in ep 2
    assert got["close_drawer"] == (1, 2)  # done in ep 1, failed in ep 3
    assert got["push_into_drawer"] == (1, 1)
    assert "lift_red_block_table" not in got and "stack_block" not in got  # never asked
    table = subtask_table([("SPIL", [np.array([2, 5, 0, 1])]), ("HULC", [np.array([0, 0])])], [a, b])
    assert table["per_task"]["HULC"]["open_drawer"] == {"done": 0, "asked": 1}
    assert "| open_drawer | 50% (1/2) | 0% (0/1) |" in table["markdown"]
    assert "| close_drawer | 50% (1/2) | – |" in table["markdown"]


def test_learning_curve_over_checkpoints_and_seeds(tmp_path, capsys):
    import matplotlib.image

    early = write_eval_info(tmp_path / "s8k", [0, 0, 1, 1])
    late = [write_eval_info(tmp_path / f"s16k_{i}", g) for i, g in enumerate(([2, 2, 1, 1], [1, 1, 0, 0]))]
    hulc = write_eval_info(tmp_path / "h8k", [0, 0, 0, 2])
    out = tmp_path / "curve"
    spec = f"SPIL=16000:{late[0]},8000:{early},16000:{late[1]}"
    assert main(["--curve", spec, "--curve", f"HULC=8000:{hulc}", "--out", str(out)]) == 0
    curve = json.loads((out / "calvin_curve.json").read_text())["methods"]
    spil, hulc_rows = curve["SPIL"], curve["HULC"]
    assert [r["steps"] for r in spil] == [8000, 16000]  # sorted by steps
    # one run: the standard error of its mean chain length
    assert spil[0]["avg_len"] == pytest.approx(0.5)
    assert spil[0]["avg_len_err"] == pytest.approx(np.std([0, 0, 1, 1], ddof=1) / 2)
    assert spil[0]["first_success"] == pytest.approx(0.5)
    # two runs at one step: their mean, and the std over the runs
    assert spil[1]["n_runs"] == 2 and spil[1]["avg_len"] == pytest.approx((1.5 + 0.5) / 2)
    assert spil[1]["avg_len_err"] == pytest.approx(0.5)
    assert spil[1]["first_success"] == pytest.approx((1.0 + 0.5) / 2)
    assert hulc_rows[0]["avg_len"] == pytest.approx(0.5) and hulc_rows[0]["first_success"] == pytest.approx(0.25)
    md = (out / "calvin_curve.md").read_text().splitlines()
    assert md[3] == "| SPIL | 16000 | 4+4 | 75.0% | 1.00 ± 0.50 |"
    png = matplotlib.image.imread(out / "calvin_curve.png")
    assert png.shape[0] > 200 and png.shape[1] > 400 and png[..., :3].std() > 0.01  # a drawn figure, not blank
    assert "| HULC | 8000 |" in capsys.readouterr().out


@pytest.mark.parametrize("spec", ["SPIL=eval/a", "SPIL=8k:eval/a", "=8000:eval/a", "SPIL=8000:"])
def test_bad_curve_spec_is_a_clear_error(tmp_path, spec, capsys):
    assert main(["--curve", spec, "--out", str(tmp_path / "o")]) == 2
    assert "METHOD=STEPS:DIR" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_curve_point_without_eval_info_names_the_file(tmp_path, capsys):
    good = write_eval_info(tmp_path / "a", [1, 0])
    assert main(["--curve", f"SPIL=8000:{good},16000:{tmp_path / 'missing'}", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "missing does not exist: expected the eval_info.json" in err and not (tmp_path / "o").exists()
