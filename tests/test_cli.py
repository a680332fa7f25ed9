"""The `wall-studio` command line: listings, errors as one line, defaults that keep the server local."""

from __future__ import annotations

import json

import pytest

from app.cli import build_parser, main


def test_tasks_json_lists_the_rubric_suite(capsys):
    assert main(["tasks", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) >= 8
    for row in rows:
        assert abs(sum(step["points"] for step in row["rubric"]) - 10.0) < 1e-9, row["name"]
        assert set(row["robots"]) <= {"aloha", "mobile_aloha"}
    assert sum(row["robots"] == ["mobile_aloha"] for row in rows) >= 2  # tasks that need the mobile base


def test_model_info_counts_on_meta_device(capsys):
    assert main(["model-info", "--preset", "wall-oss-0.5", "--json"]) == 0
    counts = json.loads(capsys.readouterr().out)
    assert counts["total"] > 4_000_000_000
    assert counts["total"] == counts["vl_expert"] + counts["action_expert"]
    assert 0 < counts["vision_tower"] < counts["vl_expert"]


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["model-info", "--preset", "nope"], "presets: cpu, cpu84, debug, wall-oss-0.5"),
        (["demos", "--task", "nope", "--root", "unused"], "valid tasks:"),
        (["demos", "--task", "seq_button_press", "--robot", "aloha", "--root", "unused"], "it supports: mobile_aloha"),
        (["demos", "--suite", "everything", "--root", "unused"], "valid suites: zero-shot, finetune-19"),
        (["demos", "--root", "unused"], "demos needs --task TASK or --suite SUITE"),
        (["eval", "--oracle", "expert", "--suite", "nope"], "unknown suite 'nope'"),
    ],
)
def test_bad_input_is_one_clear_line(argv, needle, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err


def test_servers_bind_to_loopback_by_default():
    parser = build_parser()
    assert parser.parse_args(["serve"]).host == "127.0.0.1"
    assert parser.parse_args(["serve-policy", "--checkpoint", "x"]).host == "127.0.0.1"


def test_tasks_list_their_report_category_and_suites_filter_them(capsys):
    import sim

    assert main(["tasks", "--json"]) == 0
    rows = {r["name"]: r for r in json.loads(capsys.readouterr().out)}
    assert {r["category"] for r in rows.values()} <= set(sim.CATEGORIES)
    assert rows["switch_pressing"]["category"] == "semantic" and rows["pot_lid_covering"]["category"] == "rigid"
    assert main(["tasks", "--json", "--suite", "zero-shot"]) == 0
    zero_shot = [r["name"] for r in json.loads(capsys.readouterr().out)]
    assert zero_shot == sim.suite_tasks("zero-shot") and "color_block_sorting" not in zero_shot
    assert zero_shot[:2] == ["block_sorting", "fruit_sorting"]  # the report's order, not alphabetical
    assert main(["tasks", "--suites", "--json"]) == 0
    suites = {s["suite"]: s for s in json.loads(capsys.readouterr().out)}
    assert len(sim.SUITES["zero-shot"]) == 17 and len(sim.SUITES["finetune-19"]) == 19
    for s in suites.values():  # every report task is either here or listed as missing
        assert sorted(s["tasks"] + s["missing"]) == sorted(sim.SUITES[s["suite"]])


def test_suites_expand_beside_tasks_once_each():
    from app.cli.suites import tasks_of

    assert tasks_of(["switch_pressing"], ["multitask-5"]).count("switch_pressing") == 1
    assert tasks_of(None, ["multitask-1"]) == ("cup_grasping",)


def test_eval_prints_per_category_averages():
    from app.rollouts.eval import _by_category, format_table

    tasks = {
        "switch_pressing": {"progress": 60.0, "success_rate": 0.0, "episodes": [1]},
        "block_sorting": {"progress": 80.0, "success_rate": 0.5, "episodes": [1]},
        "pot_lid_covering": {"progress": 30.0, "success_rate": 0.0, "episodes": [1]},
    }
    cats = _by_category(tasks)
    assert cats["semantic"]["progress"] == 70.0 and cats["rigid"]["progress"] == 30.0
    report = {"tasks": tasks, "average": {"progress": 170 / 3, "success_rate": 0.5 / 3}, "categories": cats}
    assert "By category: semantic 70.0 (2 tasks)  rigid 30.0 (1 task)" in format_table(report)


def test_train_suite_needs_every_dataset_of_the_suite(tmp_path):
    from policy.errors import PolicyError
    from policy.train.cli import suite_datasets

    with pytest.raises(PolicyError, match="--suite needs --data-root"):
        suite_datasets(["multitask-1"], None, None)
    with pytest.raises(PolicyError, match="no recorded dataset for aloha_cup_grasping .*wall-studio demos --suite"):
        suite_datasets(["multitask-1"], str(tmp_path), None)
    (tmp_path / "aloha_cup_grasping" / "meta").mkdir(parents=True)
    (tmp_path / "aloha_cup_grasping" / "meta" / "info.json").write_text("{}")
    assert suite_datasets(["multitask-1"], str(tmp_path), "aloha") == (str(tmp_path / "aloha_cup_grasping"),)
