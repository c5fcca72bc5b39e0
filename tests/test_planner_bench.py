"""benchmarks/planner.py's training-seeds table and its --seeds argument (the training itself is
the benchmark's job, not the suite's)."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import planner  # noqa: E402


def _row(seed, success, gap):
    sets = {name: {"success_rate": success, "optimality_gap": gap, "optimal_rate": 0.9, "episodes": 1000}
            for name in planner.TEST_SETS}
    return {"seed": seed, "training": {"cpu_s": 1200.0}, "best_frames": 524288, "test": sets, "commit": "abc1234"}


def test_the_seeds_table_has_every_seed_and_their_mean():
    lines = planner.seeds_lines([_row(0, 0.99, 19.0), _row(1, 0.97, 40.0), _row(2, 0.98, 30.0)])
    body = [line for line in lines if line.startswith("| ")]
    assert [line.split(" | ")[0] for line in body[1:4]] == ["| 0", "| 1", "| 2"]
    mean = body[-1]
    assert mean.startswith("| mean")
    # success mean 98.0 %, its min - max, and the gap's mean 29.67 with min 19.00 and max 40.00
    assert "98.0 % [" in mean and "(97.0 % - 99.0 %)" in mean
    assert "29.67 [" in mean and "(19.00 - 40.00)" in mean


def test_one_seed_has_no_mean_row():
    lines = planner.seeds_lines([_row(0, 0.99, 19.0)])
    assert not any(line.startswith("| mean") for line in lines)


@pytest.mark.parametrize("seeds", ["x", "1,1", "-1", "0,2147483648"])
def test_bad_seeds_are_refused_by_name(seeds, capsys):
    with pytest.raises(SystemExit) as e:
        planner.main(["--train", "--seeds", seeds, "--no-record", "--no-ablation"])
    assert e.value.code == 2
    assert "--seeds" in capsys.readouterr().err


def test_a_job_folder_of_mrt_train_becomes_a_seed_row(tmp_path):
    import json

    job = tmp_path / "job"
    run = job / "runs" / "mrt_envs_GridPath-v0_x"
    (run / "scalars" / "eval").mkdir(parents=True)
    (job / ".hydra").mkdir()
    (job / "runs" / "checkpoints" / "gridpath_best_s3").mkdir(parents=True)
    (job / "runs" / "checkpoints" / "gridpath_best_s3" / "best.torchrl").write_bytes(b"x")
    (job / ".hydra" / "overrides.yaml").write_text("- experiment=gridpath_best\n- experiment.seed=3\n")
    (job / "summary.json").write_text(json.dumps({"frames": 655360, "updates": 12740, "seconds": 1300.5,
                                                  "cpu_seconds": 1290.0, "run_dir": str(run), "counts": {}}))
    (run / "scalars" / "eval" / "success_rate.csv").write_text("0,0.0\n65536,0.5\n")
    (run / "scalars" / "eval" / "reward_mean.csv").write_text("0,-2988.4\n65536,-1089.7\n")
    training, best = planner.job_training(job)
    assert best.name == "best.torchrl" and training["frames"] == 655360
    assert training["command"] == "mrt-train experiment=gridpath_best experiment.seed=3"
    assert training["evaluations"] == [{"frames": 0, "success_rate": 0.0, "reward_mean": -2988.4},
                                       {"frames": 65536, "success_rate": 0.5, "reward_mean": -1089.7}]
    assert (training["wall_s"], training["cpu_s"]) == (1300.5, 1290.0)  # no time.log: the loop's own timing
    (job / "time.log").write_text("\tUser time (seconds): 1400.25\n\tSystem time (seconds): 50.75\n"
                                  "\tElapsed (wall clock) time (h:mm:ss or m:ss): 24:10.50\n")
    training, _ = planner.job_training(job)
    assert training["wall_s"] == pytest.approx(24 * 60 + 10.5) and training["cpu_s"] == pytest.approx(1451.0)
    with pytest.raises(SystemExit, match="no summary.json"):
        planner.job_training(tmp_path)


def test_a_job_with_an_absolute_checkpoint_dir_finds_its_best_model_there(tmp_path):
    """``checkpoint.dir=/abs/path`` puts the checkpoints outside the job folder: its config says where."""
    import json

    job, ckpt = tmp_path / "job", tmp_path / "elsewhere" / "gpr0"
    (job / ".hydra").mkdir(parents=True)
    ckpt.mkdir(parents=True)
    (job / ".hydra" / "overrides.yaml").write_text(f"- experiment=gridpath_best\n- checkpoint.dir={ckpt}\n")
    (job / "summary.json").write_text(json.dumps({"frames": 10, "updates": 1, "seconds": 1.0, "cpu_seconds": 1.0,
                                                  "run_dir": str(tmp_path / "gone"), "counts": {}}))
    (job / ".hydra" / "config.yaml").write_text(f"checkpoint:\n  dir: {ckpt}\n")
    with pytest.raises(SystemExit, match="found 0"):  # the folder named there holds no best model yet
        planner.job_training(job)
    (ckpt / "best.torchrl").write_bytes(b"x")
    assert planner.job_training(job)[1] == ckpt / "best.torchrl"
    (job / ".hydra" / "config.yaml").write_text("checkpoint:\n  dir: relative/gpr0\n")  # relative: not looked up
    with pytest.raises(SystemExit, match="found 0"):
        planner.job_training(job)


def test_ablation_rows_of_an_older_preset_are_marked(monkeypatch):
    """A row whose preset digest is not today's preset's is labelled with its commit, and the
    section says how many such rows there are; a row of today's preset is not."""
    held = {"success_rate": 0.9, "success_ci": [0.85, 0.93], "reward_mean": -5.0, "optimal_return_mean": -2.2,
            "optimal_rate": 0.8, "worst_return": -30.0}
    row = {"held_out": held, "cpu_s": 100.0, "frames": 65536, "best_frames": 65536,
           "settings": {"frames": 65536, "episodes": 300}}
    today = planner.preset_digest()
    record = {"machine": "m", "commit": "c", "load_before": 0.0, "load_after": 0.0,
              "ablation": {"now": {**row, "preset_digest": today, "commit": "new1"},
                           "before": {**row, "preset_digest": "0" * 16, "commit": "old1"}}}
    monkeypatch.setattr(planner, "seed_rows", lambda: [])
    text = "\n".join(planner.section_lines(record))
    assert "| now |" in text and f"| before (an older {planner.PRESET}, commit old1) |" in text
    assert "1 row(s) were trained on an older version" in text


def test_a_later_schema_key_at_its_off_value_leaves_the_preset_digest_alone():
    """The digest of today's preset is that of the same config without a key the schema gained
    later (as a row trained before it stored it), unless the key is set: then it differs."""
    from omegaconf import OmegaConf

    from mrt_train.config import load_config

    before = OmegaConf.to_container(load_config(planner.PRESET), resolve=True)
    for section, key in planner.LATER_SCHEMA_KEYS:
        del before[section][key]
    assert planner.preset_digest(OmegaConf.create(before)) == planner.preset_digest()
    assert planner.preset_digest(load_config(planner.PRESET, ["exploration.greedy_envs=16"])) != planner.preset_digest()


def test_the_validation_table_sums_failures_and_averages_gaps(tmp_path):
    def v(fail, gap):
        return {"failures": fail, "optimality_gap": gap, "episodes": 1000}

    rows = [_row(0, 0.99, 19.0), _row(1, 0.99, 19.0), _row(2, 0.99, 19.0), _row(3, 0.99, 19.0)]
    for seed, figures, frames in ((0, {"greedy": v(3, 16.0), "mirrored": v(1, 3.0)}, 524288),
                                  (1, {"greedy": v(5, 14.0), "mirrored": v(1, 5.0)}, 524288),
                                  (3, {"greedy": v(9, 30.0), "mirrored": v(9, 30.0)}, 655360)):  # another checkpoint
        (tmp_path / f"seed{seed}.json").write_text(planner.json.dumps(
            {"seed": seed, "best_frames": frames, "validation": figures}))
    lines = planner.validation_lines(rows, tmp_path)  # seed 2: not validated; seed 3: not its best model
    body = [line for line in lines if line.startswith("| ")]
    assert body[0] == "| seed | greedy: failures | greedy: gap | mirrored: failures | mirrored: gap |"
    assert body[1] == "| 0 | 3 | 16.00 | 1 | 3.00 |" and body[2] == "| 1 | 5 | 14.00 | 1 | 5.00 |"
    assert body[3] == "| all seeds (failures: sum, gap: mean) | 8 | 15.00 | 2 | 4.00 |"
    assert len(body) == 4
    assert planner.validation_lines([_row(2, 0.99, 19.0)], tmp_path) == []


def test_the_ablation_reading_counts_only_differences_outside_the_intervals():
    def row(success, optimal, frames=983040, digest="d"):
        return {"frames": frames, "preset_digest": digest,
                "held_out": {"episodes": 1000, "success_rate": success, "optimal_rate": optimal}}

    base, margin, dueling, crop = (label for label, _ in (planner.ABLATION[0], planner.ABLATION[1],
                                                          planner.ABLATION[5], planner.ABLATION[7]))
    rows = {base: row(0.991, 0.935), margin: row(0.877, 0.935), dueling: row(0.991, 0.927),
            crop: row(0.99, 0.80, frames=65536)}  # another budget: not compared
    text = planner.ablation_reading(rows)
    assert f"without {margin[2:]}: success lower, 87.7 % against 99.1 %." in text  # as good as A* equal: not named
    assert f"Within the intervals of the all-ingredients row: without {dueling[2:]}." in text
    assert crop not in text
    assert planner.ablation_reading({margin: row(0.5, 0.5)}) == ""  # nothing to compare with


def _variant_files(tmp_path):
    """The preset's validated seeds 0-2 (greedy failures 9 / 3 / 5) and a variant's seeds 0 (on 100
    maps only), 1, 2 and 7 (no preset run of it) -> rows, validation folder, variants folder."""
    def v(fail, gap):
        return {"failures": fail, "optimality_gap": gap, "episodes": 1000}

    validation, variants = tmp_path / "validation", tmp_path / "variants"
    validation.mkdir(), variants.mkdir()
    rows = [_row(0, 0.99, 19.0), _row(1, 0.99, 19.0), _row(2, 0.99, 19.0)]
    for seed, fail in ((0, 9), (1, 3), (2, 5)):
        (validation / f"seed{seed}.json").write_text(planner.json.dumps(
            {"seed": seed, "best_frames": 524288, "validation": {"greedy": {**v(fail, 2.0 * fail), "optimal_rate": 0.9}}}))
    (variants / "abcd_seed0.json").write_text(planner.json.dumps(  # 100 maps against the preset's 1000: left out
        {"seed": 0, "overrides": ["optim.lr_schedule=constant"],
         "validation": {"greedy": {"failures": 0, "optimality_gap": 0.0, "episodes": 100, "optimal_rate": 1.0}}}))
    for seed, fail in ((1, 1), (2, 2), (7, 0)):  # seed 7: no preset run to compare with, left out
        (variants / f"abcd_seed{seed}.json").write_text(planner.json.dumps(
            {"seed": seed, "overrides": ["optim.lr_schedule=constant"],
             "validation": {"greedy": {**v(fail, 1.0 * fail), "optimal_rate": 0.9 + 0.02 * seed}}}))
    return rows, validation, variants


def test_a_variant_is_shown_beside_the_presets_runs_of_the_same_seeds(tmp_path):
    rows, validation, variants = _variant_files(tmp_path)
    body = [ln for ln in planner.variant_validation_lines(rows, validation, variants) if ln.startswith("| ")]
    assert body == ["| `optim.lr_schedule=constant` | seeds | greedy: failures | greedy: gap | greedy: as good as A* |",
                    f"| {planner.PRESET} | 1, 2 | 8 (3 / 5) | 8.00 | 90.0 % |", "| the variant | 1, 2 | 3 (1 / 2) | 1.50 | 93.0 % |"]
    assert planner.variant_validation_lines(rows, validation, tmp_path / "none") == []


def test_a_missed_gap_says_why_with_the_variants_tried_and_the_loop_free_failures(tmp_path):
    """The reason names each variant's failures beside the preset's on the same seeds and the
    loop-free decoding's failures; nothing where the gap is met or no episode failed."""
    rows, validation, variants = _variant_files(tmp_path)
    thesis = next(iter(planner.TARGETS))
    test = {thesis: {"optimality_gap": 9.0, "failures": 5}}
    groups = planner.variant_groups(rows, validation, variants)
    why = planner.gap_miss_reason(test, groups, "greedy", 0)
    assert "`optim.lr_schedule=constant` 3 against 8 (seeds 1, 2)" in why
    assert "fails on 0 of these maps" in why and why.startswith("Why: ")
    assert "fails on" not in planner.gap_miss_reason(test, groups, "greedy", None)
    assert planner.gap_miss_reason({thesis: {"optimality_gap": 0.4, "failures": 0}}, groups, "greedy", 0) == ""
    assert planner.gap_miss_reason({thesis: {"optimality_gap": 0.6, "failures": 0}}, groups, "greedy", 0) == ""


def test_validate_variant_refuses_the_preset_itself_and_a_wrong_seed(tmp_path, monkeypatch):
    from omegaconf import OmegaConf

    from mrt_train.config import load_config

    cfg = load_config(planner.PRESET)
    config = OmegaConf.to_container(cfg, resolve=True)
    ckpt = tmp_path / "best.torchrl"
    ckpt.write_bytes(b"x")
    monkeypatch.setattr(planner, "load_policy", lambda path: (OmegaConf.create(config), None, {"config": config}))
    with pytest.raises(SystemExit, match="the preset itself, no override: use --validate 0="):
        planner.validate_variant(0, str(ckpt), 10, tmp_path)
    config["optim"]["lr_schedule"] = "constant"
    with pytest.raises(SystemExit, match="that run trained experiment.seed=0"):
        planner.validate_variant(1, str(ckpt), 10, tmp_path)
    with pytest.raises(SystemExit, match="no such checkpoint file"):
        planner.validate_variant(0, str(tmp_path / "missing.torchrl"), 10, tmp_path)


def _figures(success, gap, failures, seed=700000):
    return {"success_rate": success, "success_ci": [success - 0.01, min(1.0, success + 0.004)], "reward_mean": -2.2 - gap,
            "optimal_return_mean": -2.2, "optimality_gap": gap, "gap_ci": [gap * 0.5, gap * 2], "optimal_rate": 0.94,
            "worst_return": -10.0, "worst_optimal_return": -3.0, "episodes": 1000, "failures": failures, "seed": seed}


def test_the_ensemble_tables_give_each_decoding_its_verdicts():
    sets = {name: _figures(1.0, 0.1, 0) for name in planner.TEST_SETS}
    looped = {**sets, next(iter(planner.TEST_SETS)): _figures(0.998, 6.1, 2)}
    row = {"seed": 0, "members": [{"member": 0, "seed": 0, "frames": 983040, "sha256": "a"},
                                  {"member": 1, "seed": 1, "frames": 983040, "sha256": "b"}],
           "training": {"command": "mrt-train experiment=gridpath_best_ensemble", "wall_s": 1740.0, "cpu_s": 3100.0,
                        "timing": "GNU time -v of the whole mrt-train command", "machine": "m"},
           "frames": 1966080, "commit": "abc1234", "tests": {"greedy": looped, "mirrored": sets},
           "validation": {"greedy": _figures(0.999, 1.2, 1, 600000), "mirrored": _figures(1.0, 0.08, 0, 600000)}}
    text = "\n".join(planner.ensemble_lines([row]))
    assert "members: gridpath_best seeds 0, 1" in text and "29.0 wall-minutes" in text
    greedy, mirrored = (line for line in text.splitlines() if line.startswith("Against the targets (the ensemble"))
    assert "mean return within 0.5 of A*'s missed: the gap is 6.10 (2 of 1000 episodes failed)" in greedy
    assert "mean return within 0.5 of A*'s met (0 of 1000 episodes failed)" in mirrored
    assert "greedy 1 failures, gap 1.20" in text and "mirrored 0 failures, gap 0.08" in text


@pytest.mark.parametrize("item", ["0", "x=runs/a", "=runs/a", "0="])
def test_a_bad_ensemble_run_argument_is_refused(item, capsys):
    with pytest.raises(SystemExit) as e:
        planner.main(["--ensemble-run", item, "--no-record", "--no-ablation"])
    assert e.value.code == 2 and "--ensemble-run" in capsys.readouterr().err


def test_the_ensembles_validation_table_sets_each_beside_its_members(tmp_path, monkeypatch):
    import json

    def val(failures, gap):
        return {"failures": failures, "optimality_gap": gap, "episodes": 1000}

    (tmp_path / "seeds_0_2.json").write_text(json.dumps(
        {"seeds": [0, 2], "validation": {"greedy": val(0, 0.069), "mirrored": val(0, 0.068)}}))
    (tmp_path / "seeds_0_1_2.json").write_text(json.dumps(
        {"seeds": [0, 1, 2], "validation": {"greedy": val(0, 0.07), "mirrored": val(0, 0.06)}}))
    monkeypatch.setattr(planner, "validated_seeds", lambda rows, folder: {
        0: {"greedy": val(3, 7.0), "mirrored": val(1, 1.0)}, 2: {"greedy": val(5, 8.9), "mirrored": val(1, 3.0)}})
    body = [line for line in planner.ensemble_validation_lines([], tmp_path) if line.startswith("| ")]
    assert body[1] == "| 0, 2 | 0 | 0.07 | 0 | 0.07 | 0: 3 / 1, 2: 5 / 1 |"  # pairs before triples
    assert body[2].startswith("| 0, 1, 2 | 0 | 0.07 | 0 | 0.06 | 0: 3 / 1, 1: -, 2: 5 / 1 |")
    assert planner.ensemble_validation_lines([], tmp_path / "none") == []
