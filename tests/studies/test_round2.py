"""MT50 round 2's chain of arms (``studies/metaworld/round2.py``): each arm's commands, and the arms table."""

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parents[2] / "studies/metaworld"))
import round2  # noqa: E402
from metaworld_multitask import study_parser  # noqa: E402

SEEDS = list(range(100_000, 100_020))


def test_the_subset_is_the_hard_groups_and_five_medium_grasping_tasks():
    from lerobot.envs.metaworld import DIFFICULTY_TO_TASKS

    assert round2.GROUPS["hard"] == DIFFICULTY_TO_TASKS["hard"]
    assert round2.GROUPS["very_hard"] == DIFFICULTY_TO_TASKS["very_hard"]
    assert set(round2.GROUPS["medium (5 of 11)"]) < set(DIFFICULTY_TO_TASKS["medium"])
    assert len(round2.SUBSET) == len(set(round2.SUBSET)) == 16


def test_each_arm_changes_only_its_own_part_of_the_study(tmp_path):
    parsed = {arm: {stage: study_parser().parse_args(round2.arm_command(arm, tmp_path / "c", tmp_path / "r", stage))
                    for stage in round2.STAGES} for arm in round2.ARMS}
    base = parsed["base"]["eval"]
    for arm, stages in parsed.items():
        assert [a.until for a in stages.values()] == round2.STAGES
        args = stages["record"]
        assert args.tasks == round2.SUBSET and args.out == tmp_path / "c" / arm and args.results == tmp_path / "r" / arm
        assert (args.steps, args.eval_episodes, args.eval_first_seed, args.eval_max_steps) == (10_000, 20, 100_000, 500)
        assert (args.episodes, args.record_max_steps, args.policies, args.seed) == (50, 500, ["rt1"], 1000)
        changed = {k for k, v in vars(args).items() if k not in ("out", "results", "until") and v != vars(base)[k]}
        assert changed == {"base": set(), "shadows": {"render"}, "noise": {"record_noise"},
                           "history": {"rt1_args", "extend_recording"}, "state": {"rt1_args", "extend_recording"},
                           "crop": {"crop"}, "size128": {"size"}}[arm], arm
    assert parsed["shadows"]["eval"].render == "shadows" and base.render == "flat"
    assert (parsed["noise"]["eval"].record_noise, parsed["noise"]["eval"].record_noise_hold) == (0.1, 4)
    assert parsed["history"]["eval"].rt1_args == ["--policy.n_obs_steps=4", "--policy.history_stride=2"]
    assert parsed["state"]["eval"].rt1_args == ["--policy.use_state=true"]
    for arm in ("history", "state"):  # trained on a copy of base's recording
        assert parsed[arm]["record"].extend_recording == tmp_path / "c/base/dataset"
    assert parsed["crop"]["eval"].crop == [105, 120, 348, 348] and parsed["size128"]["eval"].size == 128


def test_sign_test():
    from paired import sign_test

    assert sign_test(0, 0) == 1.0 and sign_test(5, 5) == 1.0
    assert sign_test(10, 0) == sign_test(0, 10) == pytest.approx(2 / 1024)
    assert sign_test(8, 2) == pytest.approx(2 * (1 + 10 + 45) / 1024)


HOST = "AMD EPYC, 2 cores, avx2"


def study_results(successes: dict[str, list[bool]], train_s: float = 7200.0, extends: bool = False,
                  record_s: float = 2700.0, hosts: dict | None = None) -> dict:
    recording = {"wall_s": record_s, **({"extends": {"wall_s": record_s}} if extends else {})}
    evals = {t: {"success": sum(s) / len(s), "episodes": len(s), "seeds": SEEDS[: len(s)], "successes": s,
                 "wall_s": 180.0} for t, s in successes.items()}
    return {"recording": recording, "wall_s": {"train": {"rt1": train_s}},
            "policies": {"rt1": {"eval": {"default": evals}}},
            "hosts": {"record": HOST, "train/rt1": HOST} if hosts is None else hosts}


def write(results_dir: Path, arm: str, results: dict) -> None:
    (results_dir / arm).mkdir(parents=True)
    (results_dir / arm / "results.json").write_text(json.dumps(results))


def test_arms_table_scores_each_arm_against_base(tmp_path):
    half = [True] * 10 + [False] * 10
    write(tmp_path, "base", study_results({t: half for t in round2.SUBSET}))
    # shadows: 4 more successes in every task (+20 points, 64 episodes won, none lost), its recording 2x base's
    write(tmp_path, "shadows", study_results({t: [True] * 14 + [False] * 6 for t in round2.SUBSET}, record_s=5400.0))
    # noise: the same mean, other episodes (wins and losses balance)
    write(tmp_path, "noise", study_results({t: [False] * 10 + [True] * 10 for t in round2.SUBSET}))
    # history: +5 points beside a floor of 10: not resolved, however one-sided
    write(tmp_path, "history", study_results({t: [True] * 11 + [False] * 9 for t in round2.SUBSET}, extends=True))
    write(tmp_path, "crop", study_results({t: [True] * 4 + [False] * 16 for t in round2.SUBSET},  # -30 points,
                                          hosts={"record": HOST, "train/rt1": f"{HOST} avx512_bf16"}))  # elsewhere
    write(tmp_path, "state", {"recording": {"wall_s": 5.0}, "wall_s": {"train": {}}, "policies": {}})  # recorded only
    table = round2.arms_table(tmp_path, floor=0.1)
    arms = table["arms"]
    assert "change" not in arms["base"] and arms["base"]["mean"] == 0.5
    assert (arms["shadows"]["won"], arms["shadows"]["lost"], arms["shadows"]["verdict"]) == (64, 0, "pays")
    assert arms["shadows"]["change"] == pytest.approx(0.2) and arms["shadows"]["p"] < 1e-15
    assert (arms["noise"]["won"], arms["noise"]["lost"], arms["noise"]["verdict"]) == (160, 160, "no clear change")
    assert arms["history"]["p"] < 0.05 and arms["history"]["verdict"] == "no clear change"  # within the floor
    assert arms["history"]["cost"]["record_h"] == 0  # a copy of base's recording costs nothing
    assert arms["crop"]["verdict"] == "hurts" and arms["crop"]["groups"]["hard"] == pytest.approx(0.2)
    assert arms["state"] == {"stage_done": "record", "cost": {"record_h": 5 / 3600, "train_h": 0.0, "eval_h": 0.0},
                             "hosts": {}}
    assert arms["crop"]["hosts_differ"] and "extra_h" not in arms["crop"]  # trained on another machine than base
    assert arms["shadows"]["cost"] == {"record_h": 1.5, "train_h": 2.0, "eval_h": 0.8}
    # to make: 0.75 h more than base's 2.75 (recording and training), so 20 points / 0.75 h
    assert arms["shadows"]["extra_h"] == pytest.approx(0.75)
    assert arms["shadows"]["points_per_extra_h"] == pytest.approx(20 / 0.75)
    # history trains on base's recording: it costs what base costs to make, so no rate
    assert arms["history"]["extra_h"] == pytest.approx(0) and arms["history"]["points_per_extra_h"] is None
    assert round2.waits("size128", None, table) == "size128 runs once crop pays (crop: hurts)"
    assert round2.waits("size128", ["size128"], table) is None and round2.waits("noise", None, table) is None
    round2.write_table(table, tmp_path)
    md = (tmp_path / "arms.md").read_text()
    assert "more than 10.0 points" in md and "its tasks' evaluations, which ran 2 at a time" in md
    assert "| `shadows` | shadows on" in md
    assert "| 70.0 | 70.0 | 70.0 | 70.0 | +20.0 | 64 / 0 | 0.000 | **pays** | 1.5 / 2.0 / 0.8 | +0.8, +26.7 |" in md
    assert "| 0.0 / 2.0 / 0.8 | +0.0, - (within a tenth) |" in md  # history
    assert "| `state` |" in md and "record done" in md and "**hurts**" in md
    assert "| 20.0 | 20.0 | 20.0 | 20.0 | -30.0 | 0 / 96 | 0.000 | **hurts** | 0.8 / 2.0 / 0.8 | - (base was made on " \
           "another machine) |" in md
    assert f"- `crop`: recording: {HOST}; training: {HOST} avx512_bf16\n" in md
    assert f"- `state`: recording: {HOST}; training: not noted\n" in md  # (base's recording)
    assert "| assembly-v3 | 50.0 | 70.0 | 50.0 | 55.0 | 20.0 |" in md  # by task: base, shadows, noise, history, crop
    assert json.loads((tmp_path / "arms.json").read_text()) == json.loads(json.dumps(table))


def test_arms_must_share_the_evaluation_seeds(tmp_path):
    write(tmp_path, "base", study_results({t: [True, False] for t in round2.SUBSET}))
    shifted = study_results({t: [True, False] for t in round2.SUBSET})
    shifted["policies"]["rt1"]["eval"]["default"]["sweep-v3"]["seeds"] = [5, 6]
    write(tmp_path, "shadows", shifted)
    with pytest.raises(SystemExit, match="an arm and base: sweep-v3 was evaluated on seeds"):
        round2.arms_table(tmp_path, floor=0.0)


def test_the_noise_floor_is_round_ones_two_runs_on_the_subset():
    runs = [json.loads(p.read_text())["policies"]["rt1"]["eval"]["default"] for p in round2.ROUND1]
    means = [sum(r[t]["success"] for t in round2.SUBSET) / 16 for r in runs]
    assert round2.noise_floor() == pytest.approx(abs(means[0] - means[1])) and 0 < round2.noise_floor() < 0.2


def test_print_only_lists_every_stage_and_waits_for_crop(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["round2.py", "--print-only", f"--cache={tmp_path / 'c'}",
                                      f"--results={tmp_path / 'r'}"])
    round2.main()
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 3 * 6 + 1 + 2 and lines[-2] == "size128 runs once crop pays (crop: not scored)"
    assert lines[-1] == ("the full run waits until every arm is scored (not yet: base, shadows, noise, history, crop, "
                         "size128)")
    stages = [*["record", "train", "eval"] * 3, "record", "train", "train", "eval", *["record", "train", "eval"] * 2]
    assert [line.rsplit(" ", 1)[1] for line in lines[:-2]] == stages  # history (4 frames) trains in two legs
    assert [line.split("--steps ")[1].split()[0] for line in lines[9:13]] == ["10000", "5000", "10000", "10000"]
    assert not (tmp_path / "r").exists() and not (tmp_path / "c").exists()  # nothing ran, nothing written


def scored(verdicts: dict[str, str]) -> dict:
    """An arms table whose arms have these verdicts (base scored, the others as given)."""
    return {"arms": {"base": {"mean": 0.3}, **{arm: {"mean": 0.3, "verdict": v} for arm, v in verdicts.items()}}}


def test_the_full_run_takes_every_arm_that_pays_but_state():
    rest = {"noise": "no clear change", "history": "no clear change", "state": "pays", "crop": "hurts"}
    assert round2.recipe(scored({"shadows": "pays", **rest})) == (["--render", "shadows"], ["shadows"])
    flags, arms = round2.recipe(scored({"shadows": "pays", **rest, "noise": "pays", "history": "pays",
                                        "crop": "pays", "size128": "pays"}))
    assert arms == ["shadows", "noise", "history", "crop", "size128"]  # folded in, each changing its own part
    assert flags == ["--render", "shadows", "--record-noise", "0.1", "--record-noise-hold", "4",
                     "--rt1-arg=--policy.n_obs_steps=4", "--rt1-arg=--policy.history_stride=2",
                     "--crop", "105", "120", "348", "348", "--size", "128"]
    assert round2.recipe(scored({"shadows": "hurts", **rest})) == (["--render", "flat"], [])  # base's recipe
    # waiting: an arm not scored yet, or size128 once crop pays (it runs then)
    assert "not yet: history)" in round2.recipe(scored({k: v for k, v in {"shadows": "hurts", **rest}.items()
                                                        if k != "history"}))
    assert "not yet: size128)" in round2.recipe(scored({"shadows": "hurts", **rest, "crop": "pays"}))
    assert "not yet: base," in round2.recipe({"arms": {}})
    assert isinstance(round2.recipe(scored({"shadows": "hurts", **{**rest, "state": "hurts"}})), tuple)


def test_the_full_runs_stages(tmp_path):
    mt50 = tmp_path / "mt50"
    (mt50).mkdir()
    (mt50 / "recording_summary.json").write_text("{}")
    stages = {stage: study_parser().parse_args(round2.full_command(["--render", "flat"], tmp_path / "c",
                                                                    tmp_path / "r", stage, 60_000, mt50))
              for stage in round2.FULL_STAGES}
    assert [a.until for a in stages.values()] == ["record", "train", "eval", "checks", "eval"]
    for stage, args in stages.items():
        assert args.tasks == ["mt50"] and args.out == tmp_path / "c/full" and args.steps == 60_000
        assert args.extend_recording == mt50  # base's recording settings: a copy of the MT50 recording
        assert args.rt1_args == ["--policy.optimizer_schedule=cosine", "--policy.scheduler_warmup_steps=1000",
                                 "--policy.scheduler_decay_steps=60000", "--policy.scheduler_final_lr_ratio=0.1"]
        assert (args.render, args.episodes, args.record_max_steps, args.eval_max_steps) == ("flat", 50, 500, 500)
        assert (args.seen_configs, args.heldout_demos, args.eval_first_seed) == (10, 2, 100_000)
        assert len(args.paraphrase) == 3
        published = stage != "hard_20_seeds"
        assert args.results == tmp_path / ("r/full" if published else "r/full_hard_20_seeds")
        assert (args.eval_episodes, args.eval_groups) == ((10, None) if published else (20, ["hard", "very_hard"]))
    # the recipe's own recording: recorded anew; a config change adds to the schedule's
    shadows = study_parser().parse_args(round2.full_command(["--render", "shadows", "--rt1-arg=--policy.n_obs_steps=4"],
                                                            tmp_path / "c", tmp_path / "r", "record", 100, mt50))
    assert shadows.rt1_args[0] == "--policy.n_obs_steps=4"
    missing = study_parser().parse_args(round2.full_command(["--render", "flat"], tmp_path / "c", tmp_path / "r",
                                                            "record", 100, tmp_path / "gone"))
    assert missing.extend_recording == tmp_path / "c/full_first_tasks/dataset"  # (no MT50 recording here: its own)
    assert shadows.extend_recording == tmp_path / "c/full_first_tasks/dataset"
    # its own recording starts from the first 25 tasks, recorded in a stage of their own (each under 2.5 h)
    first = study_parser().parse_args(round2.first_tasks_command(["--render", "shadows"], tmp_path / "c"))
    assert first.tasks == round2.TASK_SETS["mt50"][:25] and first.until == "record" and first.act_check == ""
    assert first.out == tmp_path / "c/full_first_tasks" and first.results == tmp_path / "c/full_first_tasks/results"
    assert (first.render, first.episodes, first.record_max_steps, first.size) == ("shadows", 50, 500, 96)


def test_print_only_goes_on_to_the_full_run_once_the_arms_are_scored(tmp_path, monkeypatch, capsys):
    half = [True] * 10 + [False] * 10
    for arm in ("base", "shadows", "noise", "history", "state", "crop"):
        write(tmp_path / "r", arm, study_results({t: half for t in round2.SUBSET}))
    monkeypatch.setattr(sys, "argv", ["round2.py", "--print-only", f"--cache={tmp_path / 'c'}",
                                      f"--results={tmp_path / 'r'}", "--full-steps=500"])
    monkeypatch.setattr(round2, "MT50_RECORDING", tmp_path / "mt50")  # finished: the full run copies it
    (tmp_path / "mt50").mkdir()
    (tmp_path / "mt50/recording_summary.json").write_text("{}")
    round2.main()
    lines = capsys.readouterr().out.splitlines()
    assert lines[3 * 6 + 1] == "size128 runs once crop pays (crop: no clear change)"
    full = lines[3 * 6 + 2:]
    assert len(full) == 5 and all("--tasks mt50" in line and "--steps 500" in line for line in full)
    assert all(f"--extend-recording {tmp_path / 'mt50'} " in line for line in full)
    (tmp_path / "mt50/recording_summary.json").unlink()  # not there: first its first 25 tasks, then the rest
    round2.main()
    full = capsys.readouterr().out.splitlines()[3 * 6 + 2:]
    assert len(full) == 6 and "--tasks button-press-v3 " in full[0] and full[0].endswith("--until record")
    assert all(f"--extend-recording {tmp_path / 'c/full_first_tasks/dataset'} " in line for line in full[1:])
    assert not (tmp_path / "c").exists() and not (tmp_path / "r/arms.md").exists()
    table = round2.with_full(round2.arms_table(tmp_path / "r", 0.05), 500)
    assert table["full"] == {"flags": ["--render", "flat"], "arms": [], "steps": 500}
    round2.write_table(table, tmp_path / "r")
    assert "the arms that paid: none (base's recipe)" in (tmp_path / "r/arms.md").read_text()


def test_training_runs_in_legs_that_keep_a_stage_under_two_and_a_half_hours(tmp_path, monkeypatch, capsys):
    # a leg is 10,000 steps of the config's 2 frames at 96 px (83 min here), fewer as a sample costs more
    assert round2.CONFIG_FRAMES == 2 and round2.legs(10_000, 10_000) == [10_000]
    assert round2.legs(60_000, 10_000) == [10_000, 20_000, 30_000, 40_000, 50_000, 60_000]
    assert round2.legs(10_000, 3000) == [3000, 6000, 9000, 10_000] and round2.legs(500, 10_000) == [500]
    assert {arm: round2.leg_steps(flags) for arm, (_, flags, _) in round2.ARMS.items()} == {
        "base": 10_000, "shadows": 10_000, "noise": 10_000, "history": 5000, "state": 10_000, "crop": 10_000,
        "size128": 5000}  # 128 px: 1.78x the pixels
    assert round2.leg_steps(["--rt1-arg=--policy.n_obs_steps=6", "--size", "128"]) == 1000  # 5.3x: at least 1000
    # the full run: each leg continues the one schedule (decay over all 60,000 steps) to its own end
    ends = [study_parser().parse_args(round2.full_command(["--render", "flat"], tmp_path / "c", tmp_path / "r",
                                                          "train", 60_000, tmp_path, leg_end=end))
            for end in round2.legs(60_000, 10_000)]
    assert [a.steps for a in ends] == [10_000, 20_000, 30_000, 40_000, 50_000, 60_000]
    assert all("--policy.scheduler_decay_steps=60000" in a.rt1_args for a in ends)
    write(tmp_path / "legs", "history", {"steps": 5000, "recording": {"wall_s": 0.0}, "wall_s": {"train": {"rt1": 1.0}},
                                         "policies": {"rt1": {"eval": {}}}})  # its first leg done
    history = round2.arms_table(tmp_path / "legs", 0.05)["arms"]["history"]
    assert history["stage_done"] == "train to 5,000 of 10,000 steps"
    for arm in ("base", "shadows", "noise", "history", "state", "crop"):
        write(tmp_path / "r", arm, study_results({t: [True] * 10 + [False] * 10 for t in round2.SUBSET}))
    monkeypatch.setattr(sys, "argv", ["round2.py", "--print-only", f"--cache={tmp_path / 'c'}",
                                      f"--results={tmp_path / 'r'}"])
    monkeypatch.setattr(round2, "MT50_RECORDING", tmp_path / "gone")
    round2.main()
    full = capsys.readouterr().out.splitlines()[3 * 6 + 2:]
    assert [line.split("--until ")[1] for line in full] == ["record", "record", *["train"] * 6, "eval", "checks",
                                                            "eval"]  # (its own recording: the first tasks first)
    assert [line.split("--steps ")[1].split()[0] for line in full[2:9]] == [
        "10000", "20000", "30000", "40000", "50000", "60000", "60000"]


def test_a_stage_run_again_keeps_the_log_of_the_run_that_did_the_work(tmp_path, monkeypatch):
    """The chain runs every stage again when it starts (a finished one only says so): each run's output is
    added to the stage's log, so the recording's or training's own log survives a restart, and a failed run's
    output is kept too."""
    outputs = iter([b"recorded 50 demonstrations\n", b"already recorded\n", b"it broke\n"])

    def fake_cli(name, *args, log, echo):
        log.write_bytes(next(outputs))
        if log.read_bytes() == b"it broke\n":
            raise SystemExit(f"python failed; see {log}:\nit broke")
        return 1.0

    monkeypatch.setattr(round2, "cli", fake_cli)
    command = round2.arm_command("base", tmp_path / "c", tmp_path / "r", "record")
    assert round2.run_stage(command, tmp_path / "c/base/record", print_only=False)
    assert round2.run_stage(command, tmp_path / "c/base/record", print_only=False)
    with pytest.raises(SystemExit) as failed:
        round2.run_stage(command, tmp_path / "c/base/record", print_only=False)
    assert str(failed.value) == f"python failed; see {tmp_path / 'c/base/record.log'}:\nit broke"
    log = (tmp_path / "c/base/record.log").read_text()
    assert [line for line in log.splitlines() if not line.startswith("===== ")] == [
        "recorded 50 demonstrations", "already recorded", "it broke"]
    assert log.count("===== ") == 3 and sorted(p.name for p in (tmp_path / "c/base").iterdir()) == ["record.log"]
    assert not round2.run_stage(command, tmp_path / "c/base/print", print_only=True)  # prints; writes nothing
    assert not (tmp_path / "c/base/print.log").exists()


def test_a_new_machine_runs_no_finished_arm_again_but_records_what_other_arms_still_need(
        tmp_path, monkeypatch, capsys):
    """The committed results say which arms are finished; the cache (--cache) may be gone. A finished arm is
    neither trained nor evaluated again, and its recording is made again only while an arm still to finish
    trains on it (history and state on base's)."""
    half = [True] * 10 + [False] * 10
    write(tmp_path / "r", "base", study_results({t: half for t in round2.SUBSET}))
    write(tmp_path / "r", "shadows", {**study_results({t: half for t in round2.SUBSET[:-1]}), "steps": 10_000})
    monkeypatch.setattr(sys, "argv", ["round2.py", "--print-only", f"--cache={tmp_path / 'c'}",
                                      f"--results={tmp_path / 'r'}", "--arms", "base", "shadows"])
    round2.main()
    lines = capsys.readouterr().out.splitlines()
    reported = f"reported in {tmp_path / 'r/base/results.json'}; not run again"
    assert lines[0].endswith("--until record") and f"--out {tmp_path / 'c/base'} " in lines[0]
    assert lines[1:3] == [f"base train: {reported}", f"base eval: {reported}"]
    assert [line.rsplit(" ", 1)[1] for line in lines[3:6]] == ["record", "train", "eval"]  # one task left to evaluate
    assert lines[6:] == ["the full run waits until every arm is scored (not yet: shadows, noise, history, crop, "
                         "size128)"]
    assert not round2.reported("shadows", "eval", tmp_path / "r")
    for arm in ("history", "state"):  # base's recording is needed no more
        write(tmp_path / "r", arm, study_results({t: half for t in round2.SUBSET}))
    assert round2.reported("base", "record", tmp_path / "r")
    write(tmp_path / "r", "noise", {**study_results({t: half for t in round2.SUBSET}), "steps": 5000})
    assert not round2.reported("noise", "train", tmp_path / "r")  # evaluated after another number of steps
