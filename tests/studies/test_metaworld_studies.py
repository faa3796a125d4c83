"""The MetaWorld studies' scripts (``studies/metaworld/``) run as documented, at CI size."""

import json
import os
import shutil
import sys
from pathlib import Path

import pytest
from scheduling import lerobot_command

pytestmark = pytest.mark.slow
STUDY = Path(__file__).parents[2] / "studies/metaworld"
EXAMPLES = Path(__file__).parents[2] / "examples"
sys.path.insert(0, str(STUDY))


def run(script: str, *args: str, timeout: int = 900) -> str:
    """A study script in a subprocess, as documented; its output."""
    return lerobot_command("python", str(STUDY / script), *args, timeout=timeout)


def study_in_process(monkeypatch, capsys, *args: str) -> str:
    """``metaworld_multitask.py`` run in this process (no ~15 s of imports); returns what it printed."""
    sys.path.insert(0, str(EXAMPLES))
    from metaworld_multitask import main

    monkeypatch.setattr(sys, "argv", ["metaworld_multitask.py", *args])
    capsys.readouterr()
    main()
    return capsys.readouterr().out


MW_SMOKE = ["--tasks", "reach-v3", "--episodes=2", "--size=64", "--steps=2", "--batch-size=2", "--eval-episodes=1",
            "--eval-max-steps=4", "--act-check=reach-v3", "--crop", "80", "100", "320", "320"]


def test_metaworld_multitask_smoke(tmp_path, monkeypatch, capsys):
    # every stage of the MT10 study but data scaling (record, train RT-1 / ACT / Diffusion, evaluate each
    # setting, the checks), CI-sized; then a second run reuses every stage instead of redoing it
    args = [f"--out={tmp_path / 'mw'}", f"--results={tmp_path / 'res'}", *MW_SMOKE, "--swap", "reach-v3:push-v3",
            "--seen", "reach-v3", "--paraphrase", "reach-v3=move the gripper to the goal", "--heldout-demos=1",
            "--heldout-frames=3", "--fit-every=2", "--eval-jobs=2", "--scaling-demos", "--seen-configs=1"]
    run("metaworld_multitask.py", *args)
    results = json.loads((tmp_path / "res/results.json").read_text())
    assert results["recording"]["tasks"]["reach-v3"]["episodes"] == 2
    assert results["crop"] == results["recording"]["crop"] == [80, 100, 320, 320]
    assert results["eval"] == {"episodes": 1, "max_steps": 4, "first_seed": 10_000, "groups": None}
    from metaworld_multitask import host

    assert results["hosts"] == {stage: host() for stage in ("record", "train/rt1", "train/act", "train/diffusion")}
    for name, settings in (("rt1", ["default"]), ("act", ["chunk", "ensemble"]), ("diffusion", ["n8", "n2"])):
        entry = results["policies"][name]
        assert list(entry["eval"]) == settings and len(entry["loss_curve"]) >= 1
        for setting in settings:
            e = entry["eval"][setting]["reach-v3"]
            assert e["episodes"] == 1 and e["seeds"] == [10_000] and e["max_steps"] == 4 and e["jobs"] == 2
            assert entry["mean_success"][setting] == e["success"]
            assert (tmp_path / f"res/frames/{name}_{setting}_reach-v3.jpg").stat().st_size > 1000
    table = (tmp_path / "res/results.md").read_text()
    [swap], [seen] = results["language_swap"], results["seen_vs_unseen"]
    assert (swap["env_task"], swap["wrong_task"]) == ("reach-v3", "push-v3")
    assert swap["right"]["instruction"] != swap["wrong"]["instruction"] and swap["right"]["max_steps"] == 4
    assert seen["seen"]["seeds"] == results["recording"]["tasks"]["reach-v3"]["seeds"][:1]
    assert seen["unseen"]["seeds"] == [10_000]
    [ended] = seen["unseen"]["final_error"]
    assert ended["seed"] == 10_000 and ended["along_ray_m"] <= ended["distance_m"] >= ended["across_ray_m"]
    assert abs(ended["along_ray_m"] ** 2 + ended["across_ray_m"] ** 2 - ended["distance_m"] ** 2) < 1e-3
    assert "along the camera ray" in table or ended["success"]
    on_demos = results["seen_configs"]  # the fixed-configuration protocol's column: the demonstrations' seeds
    assert on_demos["episodes"] == 1 and list(on_demos["evals"]) == ["reach-v3"]
    assert on_demos["evals"]["reach-v3"]["seeds"] == results["recording"]["tasks"]["reach-v3"]["seeds"][:1]
    assert "On the demonstrations' own configurations" in table
    [paraphrase] = results["paraphrase"]
    assert paraphrase["task"] == "reach-v3" and paraphrase["own"]["instruction"] == "Reach a goal position"
    assert paraphrase["paraphrase"]["instruction"] == "move the gripper to the goal"
    assert paraphrase["own"]["seeds"] == paraphrase["paraphrase"]["seeds"] == [10_000]
    assert 'told "move the gripper to the goal" (never in training)' in table
    # --eval-jobs=2: the checks' six closed loops ran two at a time, each in its own process
    loops = [check[side] for check, sides in ((swap, ("right", "wrong")), (seen, ("seen", "unseen")),
                                              (paraphrase, ("own", "paraphrase"))) for side in sides]
    assert [loop["jobs"] for loop in loops] == [2] * 6
    fit = results["heldout_fit"]  # one new demonstration, measured at the one checkpoint (step 2)
    assert fit["demos"] == 1 and fit["seeds"] == {"reach-v3": [200_000]} and fit["steps"] == [2]
    [(task, measured)] = fit["tasks"].items()
    assert task == "reach-v3" and measured["ce"][0] > 0 and 0 <= measured["token_acc"][0] <= 1
    assert "Held-out fit" in table and (tmp_path / "res/heldout_fit.png").stat().st_size > 5_000
    full = results["act_full_frames"]
    assert full["task"] == "reach-v3" and full["episodes"] == 1 and "480x480 frames" in table
    assert "scaling" not in results and "Data scaling" not in table  # no --scaling-demos: no scaling stage
    assert "| reach-v3 | Reach a goal position |" in table and "ACT (ensemble)" in table and "Diffusion (n2)" in table
    assert "capped at 4 steps" in table and "evaluations, up to 2 at a time" in table
    assert (tmp_path / "res/results.png").stat().st_size > 10_000
    # the timing of --eval-jobs: the same two evaluations each way (the same episodes), as JSON
    timed = json.loads(run("time_eval_jobs.py", f"--checkpoint={tmp_path / 'mw/rt1/checkpoints/last/pretrained_model'}",
                           "--tasks", "reach-v3", "push-v3", "--episodes=1", "--max-steps=2", "--size=64",
                           f"--out={tmp_path / 'timed'}").splitlines()[-1])
    assert list(timed["wall_s"]) == ["one_at_a_time", "one_at_a_time_with_a_share", "two_at_once"]
    assert timed["same_episodes"] and timed["share_threads"] == max(1, timed["cores"] // 2)
    again = study_in_process(monkeypatch, capsys, *args)
    assert "$ " not in again  # all cached: no command line started
    only_rt1 = study_in_process(monkeypatch, capsys, *args, "--policies", "rt1")  # reports the others' cached runs
    assert "$ " not in only_rt1
    assert json.loads((tmp_path / "res/results.json").read_text()) == results
    study_in_process(monkeypatch, capsys, *args, "--until=train")  # stopped before evaluating: columns stay
    assert json.loads((tmp_path / "res/results.json").read_text()) == results
    # without the earlier outputs (another machine), the policies left out keep their reported columns and checks
    for gone in ("rt1", "act", "checks_2", *(f"eval/{p.name}" for p in (tmp_path / "mw/eval").glob("[ra]*"))):
        shutil.rmtree(tmp_path / "mw" / gone)
    assert "$ " not in study_in_process(monkeypatch, capsys, *args, "--policies", "diffusion")
    assert json.loads((tmp_path / "res/results.json").read_text()) == results
    study_in_process(monkeypatch, capsys, *args, "--until=record")  # every policy asked for, none run yet
    assert json.loads((tmp_path / "res/results.json").read_text()) == results
    from metaworld_multitask import previous_results

    assert previous_results(tmp_path / "res", {**results, "steps": 3}) == {}  # another study's are not kept
    with pytest.raises(SystemExit, match="choose another --out") as error:  # never a recording of other counts
        study_in_process(monkeypatch, capsys, *args, "--task-episodes", "reach-v3=3")
    assert str(error.value).startswith("metaworld_multitask.py: error: ") and "\n" not in str(error.value)
    # a larger recording for a new run starts from this one and records only the third demonstration
    study_in_process(monkeypatch, capsys, *MW_SMOKE, f"--out={tmp_path / 'mw3'}", f"--results={tmp_path / 'res3'}",
                     "--task-episodes", "reach-v3=3", f"--extend-recording={tmp_path / 'mw/dataset'}", "--until=record")
    recording = json.loads((tmp_path / "res3/results.json").read_text())["recording"]
    assert recording["tasks"]["reach-v3"]["episodes"] == 3 and recording["extends"]["episodes"] == {"reach-v3": 2}
    assert recording["tasks"]["reach-v3"]["seeds"][:2] == results["recording"]["tasks"]["reach-v3"]["seeds"]


def test_the_host_says_what_an_hour_here_is_an_hour_of(monkeypatch):
    from metaworld_multitask import host

    import lerobot_rt1.cpu_features

    cpu = {"model name": "AMD EPYC", "flags": "fpu sse avx2 avx512f avx512_bf16"}
    monkeypatch.setattr(lerobot_rt1.cpu_features, "cpuinfo", cpu.get)
    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    assert host() == "AMD EPYC, 2 cores, avx2 avx512_bf16"
    cpu.update({"model name": None, "flags": "fpu"})
    assert host() == "unknown CPU, 2 cores, no avx2"


def test_results_written_before_eval_groups_report_the_same_study(tmp_path):
    # a study's committed results.json from before --eval-groups (every task evaluated) is kept by a new
    # run of the same command, e.g. one recording again on a machine without the cache
    from metaworld_multitask import previous_results

    now = {"tasks": ["reach-v3"], "steps": 2, "batch_size": 2, "seed": 1, "size": 64, "crop": None,
           "eval": {"episodes": 1, "max_steps": 4, "first_seed": 10_000, "groups": None},
           "recording": {"tasks": {"reach-v3": {"seeds": [0, 1]}}}, "rt1_args": []}
    older = {**now, "eval": {"episodes": 1, "max_steps": 4, "first_seed": 10_000}, "policies": {"rt1": {}}}
    (tmp_path / "results.json").write_text(json.dumps(older))
    assert previous_results(tmp_path, now) == older
    assert previous_results(tmp_path, {**now, "eval": {**now["eval"], "groups": ["hard"]}}) == {}


def test_metaworld_scaling_stage_alone(tmp_path, monkeypatch, capsys):
    # the data-scaling stage on its own (`--scaling-only`, no MT10 recording) adds to a study's results;
    # a stopped training resumes at its checkpoint; more evaluation episodes extend the finished ones
    sys.path.insert(0, str(EXAMPLES))
    from metaworld_multitask import write_results

    alone_args = [*MW_SMOKE, "--scaling-demos", "1", "--scaling-steps=2", "--scaling-eval-episodes=1",
                  f"--out={tmp_path / 'mw'}", f"--results={tmp_path / 'res'}", "--scaling-only", "--save-every=1",
                  "--rt1-amp=off"]
    with pytest.raises(SystemExit, match="does not exist: run the study first"):
        study_in_process(monkeypatch, capsys, *alone_args)
    study = {"tasks": ["reach-v3"], "instructions": {"reach-v3": "Reach a goal position"}, "steps": 2,
             "batch_size": 2, "seed": 1000, "size": 64, "crop": None,
             "eval": {"episodes": 1, "max_steps": 4, "first_seed": 10_000},
             "recording": {"tasks": {"reach-v3": {"episodes": 2, "expert_failures_skipped": 0}}}, "policies": {},
             "wall_s": {"record": 1.0, "train": {}, "eval": {}}}
    write_results(study, tmp_path / "res")
    before_scaling = json.loads((tmp_path / "res/results.json").read_text())
    stale = tmp_path / "mw/scaling_reach-v3_runs/demos_1_train_resume_7.log"  # a leg of a run no longer there
    stale.parent.mkdir(parents=True, exist_ok=True)
    stale.write_text("step:1K smpl:2K loss:9.0\n")
    study_in_process(monkeypatch, capsys, *alone_args)
    assert not stale.exists()
    alone = json.loads((tmp_path / "res/results.json").read_text())
    assert not (tmp_path / "mw/dataset").exists() and set(alone["scaling"]["runs"]) == {"1"}
    assert {k: v for k, v in alone.items() if k != "scaling"} == before_scaling
    point = alone["scaling"]["runs"]["1"]
    assert point["demos"] == 1 and point["episodes"] == 1 and point["seeds"] == [10_000] and point["train_step"] == 2
    demos = tmp_path / "mw/scaling_reach-v3_runs/demos_1"
    trained = json.loads((demos / "checkpoints/last/pretrained_model/train_config.json").read_text())
    assert trained["dataset"]["episodes"] == [0]  # the first N demonstrations of the scaling recording
    config = json.loads((Path(__file__).parents[2] / "configs/metaworld_mt10.json").read_text())
    assert config["policy"]["use_amp"] is True and point["use_amp"] is False  # --rt1-amp=off overrides it
    table = (tmp_path / "res/results.md").read_text()
    assert "Data scaling, RT-1 on `reach-v3` alone, 64x64 frames, 2 steps in fp32" in table
    with pytest.raises(SystemExit, match=r"holds 64 px demonstrations, crop \[80, 100, 320, 320\], not 48 px"):
        study_in_process(monkeypatch, capsys, *alone_args, "--size=48")  # its recording is of other frames
    # a run stopped after its periodic checkpoint at step 1 resumes there, its wall time counted to that checkpoint
    shutil.rmtree(demos / "checkpoints/000002")
    (demos / "wall_s.json").unlink()
    (demos / "checkpoints/last").unlink()
    (demos / "checkpoints/last").symlink_to("000001")
    started = demos.parent / "demos_1_train_started.json"  # as if the first leg had stopped 10 minutes ago
    started.write_text(json.dumps({"time": json.loads(started.read_text())["time"] - 600}))
    saved = demos / "checkpoints/000001/training_state/training_step.json"
    os.utime(saved, (saved.stat().st_mtime - 600,) * 2)
    resumed = study_in_process(monkeypatch, capsys, *alone_args)
    assert "--resume=true" in resumed and (demos.parent / "demos_1_train_resume_1.log").is_file()
    assert (demos / "checkpoints/000002/pretrained_model/model.safetensors").is_file()
    first_leg, second_leg = json.loads((demos / "wall_s.json").read_text())["legs"]
    assert 0 < first_leg < point["train_wall_s"] and second_leg > 0
    # more evaluation episodes extend the finished ones: only the new seed runs, and they join in seed order
    longer = study_in_process(monkeypatch, capsys, *alone_args, "--scaling-eval-episodes=2")
    assert "lerobot-train" not in longer and "--seed=10001" in longer and "--seed=10000" not in longer
    extended = json.loads((tmp_path / "res/results.json").read_text())["scaling"]["runs"]["1"]
    assert extended["episodes"] == 2 and extended["seeds"] == [10_000, 10_001]
    assert extended["successes"][0] == point["successes"][0] and extended["wall_s"] > point["wall_s"]
    assert (demos.parent / "eval_demos_1_from10001/eval_info.json").is_file()
    assert (f"1 demos {extended['success']:.0%} ({sum(extended['successes'])}/2)"
            in (tmp_path / "res/results.md").read_text())
    # a point not (yet) evaluated on more seeds keeps its reported result instead of vanishing
    kept = study_in_process(monkeypatch, capsys, *alone_args, "--scaling-eval-episodes=3", "--policies", "act")
    assert "$ " not in kept
    assert json.loads((tmp_path / "res/results.json").read_text())["scaling"]["runs"]["1"] == extended
    # stopped again, after a checkpoint of the resumed leg: the pause before that leg is not training time
    (demos / "wall_s.json").unlink()
    longer_schedule = study_in_process(monkeypatch, capsys, *alone_args, "--scaling-steps=3")
    until_second_stop = json.loads((demos / "wall_s.json").read_text())["legs"][0]
    assert first_leg < until_second_stop < first_leg + second_leg + 1
    # the step-2 evaluation is not reported as the step-3 model's: it runs again
    assert "--seed=10000" in longer_schedule
    assert json.loads((tmp_path / "res/results.json").read_text())["scaling"]["runs"]["1"]["train_step"] == 3
    # the shorter schedule asked for again: its own checkpoint and wall, not the continued run's
    shorter = study_in_process(monkeypatch, capsys, *alone_args)
    assert "lerobot-train" not in shorter and "checkpoints/000002/pretrained_model" in shorter
    again = json.loads((tmp_path / "res/results.json").read_text())["scaling"]["runs"]["1"]
    assert again["train_step"] == 2 and again["train_wall_s"] == extended["train_wall_s"]
    from metaworld_multitask import train

    (demos / "finished_schedules.json").unlink()  # a run continued with no record of its shorter schedule
    with pytest.raises(SystemExit, match=r"is trained to 3 steps and holds no finished 2-step schedule .*: ask "
                                         r"for 3 steps or choose another --out$"):
        train("rt1", tmp_path / "unused", demos, 2, 2, 1000, 64, tmp_path / "unused.json")


def test_metaworld_loss_curve_over_resumed_legs(tmp_path):
    # each leg counts from the checkpoint it resumed; what a stopped leg logged after that checkpoint is
    # dropped (trained again); a first log holding appended legs (older runs) counts only its own lines
    sys.path.insert(0, str(EXAMPLES))
    from metaworld_multitask import training_losses

    def log(*values):
        return "".join(f"\rstep:1K smpl:2K ep:0 epch:0.01 loss:{v} grdn:1.0 lr:1e-4\n" for v in values)

    (tmp_path / "act_train.log").write_text(log(1.0, 0.9, 0.8) + "INFO Resuming data order\n" + log(7.0, 7.0))
    (tmp_path / "act_train_resume_50.log").write_text("INFO Resuming data order\n" + log(0.7, 0.6, 0.5))
    (tmp_path / "act_train_resume_100.log").write_text(log(0.4, 0.3))
    (tmp_path / "act_1_train_resume_25.log").write_text(log(9.0))  # another run's leg is not joined
    assert training_losses(tmp_path / "act", 25) == [(25, 1.0), (50, 0.9), (75, 0.7), (100, 0.6), (125, 0.4),
                                                     (150, 0.3)]


def test_metaworld_results_pending_and_skipped(tmp_path, monkeypatch):
    # a study stopped half-way (and without ACT / Diffusion): unfinished cells say so, no "nan", no empty legend
    sys.path.insert(0, str(EXAMPLES))
    from metaworld_multitask import write_results

    results = {"tasks": ["reach-v3", "push-v3"], "instructions": {"reach-v3": "Reach a goal position",
                                                                  "push-v3": "Push the puck to a goal"},
               "steps": 2, "batch_size": 2, "seed": 1, "size": 64,
               "eval": {"episodes": 2, "max_steps": 5, "first_seed": 10_000},
               "recording": {"tasks": {"reach-v3": {"episodes": 20, "expert_failures_skipped": 1}}},
               "policies": {"rt1": {"label": "RT-1", "train_wall_s": 60.0, "loss_curve": [(1, 5.0), (2, 4.0)],
                                    "loss_name": "token cross-entropy",
                                    "eval": {"default": {"reach-v3": {"success": 0.5, "episodes": 2, "wall_s": 30}}}}},
               "wall_s": {"record": 120.0, "train": {"rt1": 60.0}, "eval": {"rt1/default": 30.0}}}
    write_results(results, tmp_path / "res")
    table = (tmp_path / "res/results.md").read_text()
    assert "| task | instruction | demonstrations | RT-1 |\n" in table and "ACT" not in table and "nan" not in table
    assert "| reach-v3 | Reach a goal position | 20 (1 skipped) | 1/2 |" in table
    assert "| push-v3 | Push the puck to a goal | - | not run yet |" in table
    assert "| **mean** | | | - |" in table and "RT-1 evaluation 0.5 min (1 of 2 tasks so far)" in table
    written = json.loads((tmp_path / "res/results.json").read_text())
    assert written["policies"]["rt1"]["mean_success"] == {"default": None}
    results["policies"]["rt1"]["eval"]["default"]["push-v3"] = {"success": 1.0, "episodes": 2, "wall_s": 30}
    write_results(results, tmp_path / "res")
    assert "| **mean** | | | **75%** |" in (tmp_path / "res/results.md").read_text()
    assert "RT-1 evaluation 0.5 min." in (tmp_path / "res/results.md").read_text()  # both tasks: no "so far"
    assert (tmp_path / "res/results.png").stat().st_size > 1000
    # ACT trained, not evaluated: its cells say so, and the success plot has no bars or legend entry for it
    from matplotlib.figure import Figure

    legends, save = [], Figure.savefig

    def save_and_record_legend(fig, *args, **kwargs):
        legend = fig.axes[0].get_legend()
        legends.append([text.get_text() for text in legend.get_texts()] if legend else None)
        return save(fig, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", save_and_record_legend)
    act = {"label": "ACT", "train_wall_s": 60.0, "loss_curve": [(1, 3.0)], "loss_name": "L1 + KL", "eval": {}}
    write_results({**results, "policies": {**results["policies"], "act": act}}, tmp_path / "act")
    assert legends[-1] == ["RT-1"]
    assert "| reach-v3 | Reach a goal position | 20 (1 skipped) | 1/2 | not run yet | not run yet |" in (
        tmp_path / "act/results.md").read_text()
    # only the recording has run: the table has no policy column, and its rows no stray cell
    write_results({**results, "policies": {}, "wall_s": {"record": 120.0, "train": {}, "eval": {}}}, tmp_path / "bare")
    rows = [line for line in (tmp_path / "bare/results.md").read_text().splitlines() if line.startswith("|")]
    assert rows[0] == "| task | instruction | demonstrations |" and rows[-1] == "| **mean** | | |"
    assert {row.count("|") for row in rows} == {4}
    assert legends == [["RT-1"], None]  # nothing evaluated: no legend at all


def test_metaworld_goal_view(tmp_path, monkeypatch):
    # the goal dot is found where the camera projects the goal, and goals along one camera ray land on
    # the same pixel; reach's goal box leaves a single-view depth ambiguity, push's (on the table) none
    sys.path.insert(0, str(EXAMPLES))
    from metaworld_goal_view import main

    out = tmp_path / "goal_view.json"
    monkeypatch.setattr(sys, "argv", ["metaworld_goal_view.py", "--tasks", "reach-v3", "push-v3", "--seeds", "10000",
                                      "--samples=500", f"--output={out}"])
    main()
    reach, push = json.loads(out.read_text())
    for task in (reach, push):
        [seed] = task["seeds"]
        assert 3 <= seed["dot_pixels"] <= 40 and seed["ray_ends_shift_px"] < 1.5
        assert 2 < seed["px_per_success_radius"] < 8
    assert 0.05 < reach["seeds"][0]["ray_in_goal_box_m"] < 0.3 and push["seeds"][0]["ray_in_goal_box_m"] < 0.05
    assert 0.5 < reach["single_view_ceiling"] < 0.95 and push["single_view_ceiling"] == 1.0


def test_final_error_is_measured_before_metaworlds_reset():
    # LeRobot's MetaworldEnv resets a solved episode inside step(): the end state must be read before that
    from metaworld_multitask import step_measuring_end

    class Env:  # steps a position; resets it to 0 inside step() when the step reaches the goal, as LeRobot does
        position = 0

        def step(self, action):
            self.position += action
            solved = self.position >= 3
            if solved:
                self.reset()
            return self.position, 0.0, solved, False, {"is_success": solved}

        def reset(self, *args, **kwargs):
            self.position = 0

    env = Env()
    (_, _, terminated, _, _), ended = step_measuring_end(env, 2, lambda: env.position)
    assert not terminated and ended is None
    (_, _, terminated, _, _), ended = step_measuring_end(env, 2, lambda: env.position)
    assert terminated and ended == 4 and env.position == 0  # measured at the end, then reset
    assert "reset" not in vars(env)  # the env's own reset is back


def test_mt50_is_scored_by_difficulty_group_as_published(tmp_path):
    """The published MT50 "Avg" is the plain mean of the four group means (easy 28, medium 11, hard 6, very
    hard 5 tasks), not the mean over the 50 tasks; both are reported, and each group."""
    from metaworld_multitask import _mt50, difficulty_groups, group_success, write_results

    tasks = _mt50()
    groups = difficulty_groups(tasks)
    assert {g: len(m) for g, m in groups.items()} == {"easy": 28, "medium": 11, "hard": 6, "very_hard": 5}
    assert difficulty_groups(["reach-v3", "push-v3"]) == {}  # no whole group: no group rows
    # every easy task solved, 3/10 of assembly (hard), nothing else: pooled 28.3/50, groups (1 + 0 + 0.05 + 0) / 4
    evals = {}
    for t in tasks:
        solved = t in groups["easy"]
        evals[t] = {"success": float(solved), "episodes": 10, "wall_s": 1, "successes": [solved] * 10,
                    "max_rewards": [10.0 if solved else 0.5 + i for i in range(10)]}
    evals["assembly-v3"].update(success=0.3, successes=[True] * 3 + [False] * 7,
                                max_rewards=[10.0] * 3 + [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0])
    scored = group_success(evals, groups)
    assert scored["groups"] == pytest.approx({"easy": 1.0, "medium": 0.0, "hard": 0.05, "very_hard": 0.0})
    assert scored["group_mean"] == pytest.approx(0.2625)
    assert group_success({t: evals[t] for t in tasks[:-1]}, groups)["group_mean"] is None  # one task still running
    two = {g: groups[g] for g in ("hard", "very_hard")}  # a subset's groups: no "Avg" (it needs all four)
    assert group_success(evals, two) == {"groups": {"hard": pytest.approx(0.05), "very_hard": 0.0},
                                         "group_mean": None}
    results = {"tasks": tasks, "instructions": {t: t for t in tasks}, "steps": 2, "batch_size": 2, "seed": 1,
               "size": 64, "eval": {"episodes": 10, "max_steps": 500, "first_seed": 10_000},
               "recording": {"tasks": {"assembly-v3": {"episodes": 50, "expert_failures_skipped": 2}},
                             "shadows": False, "multisampling": False},
               "policies": {"rt1": {"label": "RT-1", "train_wall_s": 1.0, "loss_curve": [(1, 5.0)],
                                    "loss_name": "token cross-entropy", "eval": {"default": evals}}},
               "wall_s": {"record": 1.0, "train": {"rt1": 1.0}, "eval": {"rt1/default": 1.0}}}
    from metaworld_multitask import seen_configs_lines

    assert seen_configs_lines(results, groups) == []  # not run: no line
    on_demos = {t: {**e, "success": 1.0} for t, e in evals.items() if t not in groups["very_hard"]}
    results["seen_configs"] = {"episodes": 10, "evals": on_demos, **group_success(on_demos, groups)}
    write_results(results, tmp_path / "res")
    table = (tmp_path / "res/results.md").read_text()
    # every task but the very hard ones solved on its demonstrations' configurations: (1 + 1 + 1 + 0 groups) / 4
    assert ("45 of 50 tasks run, mean 100.0 %; by group (these configurations / unseen seeds): easy 100.0 / 100.0, "
            "medium 100.0 / 0.0, hard 100.0 / 5.0, very hard - / 0.0; mean of the group means - / 26.2.") in table
    assert "rendered without shadows, reflections or multisampling in recording and evaluation alike" in table
    assert "| **mean over tasks (pooled)** | | | **57%** |" in table
    assert "| **easy (28 tasks)** | | | **100%** |" in table and "| **very hard (5 tasks)** | | | **0%** |" in table
    assert "| **mean of the group means (published \"Avg\")** | | | **26%** |" in table
    subset = [*groups["hard"], *groups["very_hard"]]  # the hard and very-hard groups alone: no "Avg"
    write_results({**results, "tasks": subset, "seen_configs": None, "policies": {"rt1": {
        **results["policies"]["rt1"], "eval": {"default": {t: evals[t] for t in subset}}}}}, tmp_path / "subset")
    on_subset = (tmp_path / "subset/results.md").read_text()
    assert "mean of the group means" not in on_subset
    assert "| policy | hard (6) | very hard (5) | Avg | pooled over 11 |" in on_subset
    assert "| **RT-1, here** | 5.0 | 0.0 | - | 2.7 |" in on_subset
    assert '| **mean of the group means (published "Avg")** | | | **26%** |' in table
    # beside the published table: SmolVLA-0.45B's groups, the others' Avg alone, then this run's row
    assert "| SmolVLA-0.45B (published) | 82.5 | 41.8 | 45.0 | 60.0 | 57.3 | - |" in table
    assert "| Evo-1 (published) | - | - | - | - | 80.6 | - |" in table
    assert "| **RT-1, here** | 100.0 | 0.0 | 5.0 | 0.0 | 26.2 | 56.6 |" in table
    # the tasks under 50 %, by group, with the median best reward of their failed and their solved episodes
    short = table.split("Where RT-1 falls short")[1]
    assert "- easy:" not in short
    assert "assembly 3/10 (4.0 vs 10.0; 2)" in short  # failed episodes' best rewards 1..7: median 4
    assert "bin-picking 0/10 (5.0 vs -; -)" in short  # 0.5..9.5: median 5; none solved
    written = json.loads((tmp_path / "res/results.json").read_text())
    assert written["policies"]["rt1"]["group_success"]["default"]["group_mean"] == pytest.approx(0.2625)
    from PIL import Image

    with Image.open(tmp_path / "res/results.png") as plot:  # fifty tasks: a wider panel; no scaling panel
        assert plot.width > 4.5 * plot.height  # (ten tasks and the scaling panel: ~4)


def test_evaluation_split_by_difficulty_group(tmp_path):
    """``--eval-groups`` splits the evaluation stage by group; a group not wholly among the tasks is a
    one-line error naming the groups there are. The results table tells a task outside the groups from one
    still to run."""
    from metaworld_multitask import _mt50, difficulty_groups, tasks_to_evaluate, write_results

    tasks = _mt50()
    groups = difficulty_groups(tasks)
    assert tasks_to_evaluate(tasks, None) == set(tasks)
    assert tasks_to_evaluate(tasks, ["easy"]) == set(groups["easy"])
    assert tasks_to_evaluate(tasks, ["medium", "hard", "very_hard"]) == set(tasks) - set(groups["easy"])
    with pytest.raises(SystemExit, match=r"--eval-groups \['hardest'\].*\['easy', 'medium', 'hard', 'very_hard'\]"):
        tasks_to_evaluate(tasks, ["hardest"])
    with pytest.raises(SystemExit, match="here none") as error:
        tasks_to_evaluate(["reach-v3", "push-v3"], ["easy"])  # MT10 holds no whole group
    assert "\n" not in str(error.value)

    done = {t: {"success": 0.5, "episodes": 20, "wall_s": 1, "successes": [True, False] * 10,
                "max_rewards": [10.0, 1.0] * 10} for t in groups["hard"]}  # very hard still running
    results = {"tasks": tasks, "instructions": {t: t for t in tasks}, "steps": 2, "batch_size": 2, "seed": 1,
               "size": 64, "eval": {"episodes": 20, "max_steps": 500, "first_seed": 10_000,
                                    "groups": ["hard", "very_hard"]},
               "recording": {"tasks": {}, "shadows": False, "multisampling": False},
               "policies": {"rt1": {"label": "RT-1", "train_wall_s": 1.0, "loss_curve": [(1, 5.0)],
                                    "loss_name": "token cross-entropy", "eval": {"default": done}}},
               "wall_s": {"record": 1.0, "train": {"rt1": 1.0}, "eval": {"rt1/default": 1.0}}}
    write_results(results, tmp_path / "res")
    table = (tmp_path / "res/results.md").read_text()
    assert "| **RT-1, here** | - | - | 50.0 | - | - | - |" in table  # easy medium hard very-hard Avg pooled
    assert "| reach-v3 | reach-v3 | - | outside --eval-groups |" in table
    assert "| assembly-v3 | assembly-v3 | - | 10/20 |" in table
    assert "| shelf-place-v3 | shelf-place-v3 | - | not run yet |" in table
    assert "| **hard (6 tasks)** | | | **50%** |" in table
    del results["eval"]["groups"]  # results written before the field existed: every task is to be run
    write_results(results, tmp_path / "old")
    assert "| reach-v3 | reach-v3 | - | not run yet |" in (tmp_path / "old/results.md").read_text()


def test_evaluations_at_once_share_the_cores(monkeypatch):
    """``--eval-jobs N``: each of N evaluations at once gets its share of the cores' threads (at least one),
    for PyTorch and for Mesa's software renderer; one alone keeps this process's environment."""
    from metaworld_multitask import job_threads

    assert job_threads(1) is None
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 2, 3})
    two, eight = job_threads(2), job_threads(8)
    assert {k: two[k] for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "LP_NUM_THREADS")} == dict.fromkeys(
        ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "LP_NUM_THREADS"), "2")
    assert eight["OMP_NUM_THREADS"] == eight["LP_NUM_THREADS"] == "1" and two["PATH"] == os.environ["PATH"]


def test_heldout_frames_and_rank_correlation():
    """The held-out measurement's frame choice (evenly spaced over a task's episodes; two tasks may share an
    instruction, so episodes are told apart by task) and the rank correlation it reports."""
    from heldout_fit import task_frames
    from metaworld_multitask import spearman

    episodes = [("push-v3", 0, 10), ("push-v3", 10, 14), ("push-back-v3", 14, 16)]
    assert task_frames(episodes, 4) == {"push-v3": [0, 3, 7, 10], "push-back-v3": [14, 15]}
    assert spearman([3.0, 1.0, 3.0, 2.0], [4.0, 1.0, 4.0, 2.0]) == pytest.approx(1.0)  # ties ranked alike
    assert spearman([0.1, 0.5, 0.9], [0.0, 0.2, 1.0]) == pytest.approx(1.0)
    assert spearman([0.1, 0.5, 0.9], [1.0, 0.2, 0.0]) == pytest.approx(-1.0)
    assert spearman([0.1, 0.5, 0.9], [1.0, 1.0, 1.0]) is None  # every task solved: no ranking


def test_evaluation_seeds_are_unseen_by_the_task():
    """Task i's demonstrations use seeds 1000 * i + attempt, so in MT50 the eleventh task's first ones are
    the default evaluation seeds 10000..: the study refuses those, naming the task and a first seed that works."""
    from metaworld_multitask import check_unseen

    recording = {"tasks": {"reach-v3": {"seeds": [0, 1], "skipped_seeds": []},
                           "drawer-close-v3": {"seeds": [10_000, 10_002, 10_003], "skipped_seeds": [10_001]}}}
    with pytest.raises(SystemExit, match=r"drawer-close-v3's demonstration seeds \[10000, 10001, 10002, 10003\]: "
                                         r"pass --eval-first-seed above 10003$") as error:
        check_unseen(recording, range(10_000, 10_010))
    assert "\n" not in str(error.value)
    check_unseen(recording, range(20_000, 20_010))  # no task recorded these: nothing raised
    check_unseen({"tasks": {"reach-v3": {"seeds": [10_000]}}}, range(10_001, 10_011))  # an older summary, no skips


def test_group_frame_sheets(tmp_path):
    """One sheet per difficulty group once all its tasks are evaluated: each task's frame sheet as a row."""
    from metaworld_multitask import group_frame_sheets
    from PIL import Image

    groups = {"easy": ["reach-v3", "push-v3"], "hard": ["assembly-v3"]}
    for i, task in enumerate(["reach-v3", "push-v3", "assembly-v3"]):
        Image.new("RGB", (300, 200), (60 * i, 80, 120)).save(tmp_path / f"rt1_default_{task}.jpg")
    evals = {"reach-v3": {"success": 1.0, "episodes": 10}, "push-v3": {"success": 0.3, "episodes": 10}}
    group_frame_sheets(tmp_path, "rt1_default", groups, evals)
    sheet = Image.open(tmp_path / "rt1_default_group_easy.jpg")
    assert sheet.size == (230 + 300, 400)
    assert not (tmp_path / "rt1_default_group_hard.jpg").exists()  # assembly-v3 not evaluated yet
    top, bottom = sheet.getpixel((230 + 150, 100)), sheet.getpixel((230 + 150, 300))
    assert abs(top[0] - 0) < 12 and abs(bottom[0] - 60) < 12  # rows in the group's order


def test_demonstration_grasps(tmp_path):
    """Which tasks' experts close the gripper partway through, read from the recording's actions; episodes are
    matched to tasks by their stored order (push and push-back share one instruction), checked against the
    instructions, also for a recording that extends another; results.md compares RT-1's success on both kinds."""
    import numpy as np
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from metaworld_multitask import demonstration_grasps, grasp_lines, recorded_episode_tasks

    said = {"pick-place-v3": "Pick and place a puck to a goal", "push-v3": "Push the puck to a goal",
            "push-back-v3": "Push the puck to a goal"}
    grips = [("pick-place-v3", [-1, -1, 1, 1]), ("pick-place-v3", [-1, -1, -1]), ("push-v3", [1, 1, 1]),
             ("push-back-v3", [-1, 0, 0.6]), ("pick-place-v3", [1, -1, 1])]  # the last one added by an extension
    dataset = LeRobotDataset.create(repo_id="local/grasps", fps=80, root=tmp_path / "grasps", use_videos=False,
                                    features={"action": {"dtype": "float32", "shape": (4,), "names": None}})
    for task, grip in grips:
        for g in grip:
            dataset.add_frame({"action": np.array([0, 0, 0, g], np.float32), "task": said[task]})
        dataset.save_episode()
    dataset.finalize()
    recording = {"tasks": {"pick-place-v3": {"episodes": 3, "description": said["pick-place-v3"]},
                           "push-v3": {"episodes": 1, "description": said["push-v3"]},
                           "push-back-v3": {"episodes": 1, "description": said["push-back-v3"]}},
                 "extends": {"episodes": {"pick-place-v3": 2, "push-v3": 1, "push-back-v3": 1}}}
    assert recorded_episode_tasks(recording) == [task for task, _ in grips]
    grasps = demonstration_grasps(tmp_path / "grasps", recording)
    assert grasps == pytest.approx({"pick-place-v3": 2 / 3, "push-v3": 0.0, "push-back-v3": 1.0})
    del recording["extends"]  # read as task by task, the third episode (push's) would be pick-place's
    with pytest.raises(ValueError, match=r"episode 2 has the tasks \['Push the puck to a goal'\], expected "
                                         r"\['Pick and place a puck to a goal'\] \(pick-place-v3\)$"):
        demonstration_grasps(tmp_path / "grasps", recording)
    evals = {"pick-place-v3": {"success": 0.2}, "push-v3": {"success": 1.0}, "push-back-v3": {"success": 0.4}}
    results = {"policies": {"rt1": {"eval": {"default": evals}}}, "demonstration_grasps": grasps}
    [_, line] = grasp_lines(results, {"hard": ["pick-place-v3", "push-v3", "push-back-v3"]})
    assert line.startswith("Grasping: RT-1's mean success is 30% (2 tasks) where the expert closes the gripper")
    assert "100% (1 task) where it keeps one gripper command" in line
    assert line.endswith("(by group, grasping against not: hard 30% (2 tasks) against 100% (1 task)).")
    assert grasp_lines({**results, "policies": {"rt1": {"eval": {"default": {}}}}}, {}) == []  # not evaluated yet


def test_compare_runs(tmp_path, monkeypatch, capsys):
    """Two runs of one MT50 command set side by side: group scores, the published Avg and their differences,
    the tasks far apart, episodes paired by seed; runs of different studies or seeds are refused by name."""
    from compare_runs import compare, main
    from metaworld_multitask import _mt50, difficulty_groups

    tasks = _mt50()
    medium = difficulty_groups(tasks)["medium"]
    seeds = list(range(100_000, 100_010))

    def study(solved: dict[str, int]) -> dict:  # task -> episodes solved (the first ones)
        evals = {t: {"success": solved.get(t, 5) / 10, "seeds": seeds,
                     "successes": [i < solved.get(t, 5) for i in range(10)]} for t in tasks}
        return {"tasks": tasks, "steps": 30_000, "batch_size": 16, "seed": 1000, "size": 96, "crop": None,
                "eval": {"episodes": 10, "max_steps": 500, "first_seed": 100_000},
                "recording": {"tasks": {t: {"seeds": [0, 1]} for t in tasks}},
                "policies": {"rt1": {"eval": {"default": evals}}}}

    a, b = study({}), study({t: 8 for t in medium} | {"reach-v3": 4})  # medium +30 points, reach (easy) -10
    swap = lambda right, wrong: {"env_task": "drawer-open-v3", "right": {"success": right},  # noqa: E731
                                 "wrong": {"success": wrong}}
    a["language_swap"], b["language_swap"] = [swap(0.9, 0.1)], [swap(1.0, 0.2)]
    b["paraphrase"] = [{"task": "window-close-v3", "own": {"success": 1.0}, "paraphrase": {"success": 0.9}}]
    for name, run in (("one", a), ("two", b)):
        (tmp_path / name).mkdir()
        (tmp_path / name / "results.json").write_text(json.dumps(run))
    monkeypatch.setattr(sys, "argv", ["compare_runs.py", str(tmp_path / "one"), str(tmp_path / "two"),
                                      "--labels", "run 1", "run 2", "--out", str(tmp_path / "runs.md")])
    main()
    table = (tmp_path / "runs.md").read_text()
    assert "| medium (11 tasks) | 50.0% | 80.0% | +30.0 |" in table
    assert "| easy (28 tasks) | 50.0% | 49.6% | -0.4 |" in table  # one task in 28 one episode lower
    assert "| **Avg (mean of the group scores, as published)** | 50.0% | 57.4% | +7.4 |" in table
    assert "| mean over tasks (pooled) | 50.0% | 56.4% | +6.4 |" in table
    assert "Both runs together: Avg 53.7%, the two runs 7.4 points apart." in table
    assert "Per task: 39 of 50 tasks within one episode in ten of each other; 11 three or more episodes apart: " \
           "basketball-v3 (50.0% -> 80.0%)," in table
    assert "466 of 500 end the same way; 1 are solved by run 1 alone, 33 by run 2 alone (two-sided sign test on " \
           "them: p = 4.1e-09)." in table
    assert "| reach-v3 | 50.0% | 40.0% |" in table
    # a check both runs made is paired; one made by a single run is not
    assert "| language swap: told its own instruction / the opposite task's | drawer-open-v3 | 90.0% / 10.0% | " \
           "100.0% / 20.0% |" in table and "paraphrase:" not in table
    figures = json.loads((tmp_path / "runs.json").read_text())
    assert figures["episodes"] == {"same": 466, "first_only": 1, "second_only": 33, "total": 500,
                                   "sign_test_p": pytest.approx(2 * (1 + 34) / 2**34)}  # 2 (C(34, 0) + C(34, 1)) / 2^34
    assert figures["labels"] == ["run 1", "run 2"] and figures["tasks"]["reach-v3"] == [0.5, 0.4]
    evals = lambda r: r["policies"]["rt1"]["eval"]["default"]  # noqa: E731
    with pytest.raises(ValueError, match=r"not the same study: they differ in \['steps'\]$"):
        compare(a, evals(a), {**b, "steps": 20_000}, evals(b))
    evals(b)["door-open-v3"]["seeds"] = list(range(10))
    with pytest.raises(ValueError, match=r"^door-open-v3: evaluated on seeds \[100000, "):
        compare(a, evals(a), b, evals(b))
    del evals(b)["door-open-v3"]
    (tmp_path / "two" / "results.json").write_text(json.dumps(b))
    with pytest.raises(SystemExit, match=r"has no rt1/default evaluation of 1 of its 50 tasks \(first: door-open"):
        main()


def test_pretrain_then_fine_tune_against_scratch(tmp_path, monkeypatch, capsys):
    # the ML45-style study at CI size: a recording of two tasks, one held out; pretrain on the other, then
    # the held-out task fine-tuned from the pretrained model and trained from scratch on its first demonstration
    study_in_process(monkeypatch, capsys, f"--out={tmp_path / 'mw'}", f"--results={tmp_path / 'rec'}", "--tasks",
                     "reach-v3", "push-v3", "--episodes=2", "--size=64", "--record-max-steps=150", "--render=flat",
                     "--policies", "rt1", "--act-check=reach-v3", "--until=record")
    args = [f"--recording={tmp_path / 'mw/dataset'}", f"--out={tmp_path / 'ml'}", f"--results={tmp_path / 'res'}",
            "--held-out", "push-v3", "--demos=1", "--pretrain-steps=2", "--finetune-steps=2", "--batch-size=2",
            "--size=64", "--eval-episodes=1", "--eval-max-steps=3",
            f"--config={STUDY.parents[1] / 'configs/quickstart.json'}"]
    import pretrain_finetune

    evaluated = []  # the evaluation itself is metaworld_multitask.evaluate, run by the MT10 smoke test

    def evaluate(checkpoint, task, out, episodes, max_steps, size, setting, render, first_seed):
        evaluated.append((checkpoint, task, render))
        return {"successes": [True], "episodes": episodes, "seeds": list(range(first_seed, first_seed + episodes))}

    monkeypatch.setattr(pretrain_finetune, "evaluate", evaluate)
    monkeypatch.setattr(sys, "argv", ["pretrain_finetune.py", *args])
    pretrain_finetune.main()
    assert [(c.parents[2].name, t, r) for c, t, r in evaluated] == [("pretrained", "push-v3", "flat"),
                                                                   ("scratch", "push-v3", "flat")]
    results = json.loads((tmp_path / "res/results.json").read_text())
    assert results["pretrain"]["tasks"] == 1 and results["pretrain"]["episodes"] == 2
    assert results["pretrain"]["steps_done"] == 2
    push = results["runs"]["push-v3"]
    assert push["pretrained"]["demos"] == push["scratch"]["demos"] == [2]  # push's first demonstration
    for arm in ("pretrained", "scratch"):
        assert push[arm]["eval"]["episodes"] == 1 and push[arm]["eval"]["seeds"] == [100_000]
    train_config = json.loads((tmp_path / "ml/push-v3/pretrained/checkpoints/last/pretrained_model/train_config.json")
                              .read_text())
    assert train_config["policy"]["pretrained_path"].endswith("pretrain/checkpoints/000002/pretrained_model")
    assert train_config["dataset"]["episodes"] == [2]
    table = (tmp_path / "res/results.md").read_text()
    assert "| push-v3 | 1/1 | 1/1 |" in table and "| all | 1/1 | 1/1 |" in table
    assert "solved 0 that the model from scratch did not, and the reverse 0; two-sided sign test p = 1.000" in table


def test_time_renders_prints_each_renders_cost(monkeypatch, capsys):
    # each render is timed by a child process of its own (here run in this process, to spare CI their imports)
    import contextlib
    import io
    import subprocess

    import time_renders

    children = []

    def child(cmd, **kwargs):
        children.append(cmd)
        with monkeypatch.context() as m, contextlib.redirect_stdout(io.StringIO()) as out:
            m.setattr(sys, "argv", cmd[1:])
            time_renders.main()
        return subprocess.CompletedProcess(cmd, 0, stdout=out.getvalue(), stderr="")

    monkeypatch.setattr(time_renders.subprocess, "run", child)
    monkeypatch.setattr(sys, "argv", ["time_renders.py", "--tasks", "reach-v3", "--frames=2", "--rounds=2",
                                      "--renders", "flat", "shadows", "--shadow-sizes", "4096"])
    capsys.readouterr()
    time_renders.main()
    timed = json.loads(capsys.readouterr().out.splitlines()[-1])
    one = (sys.executable, time_renders.__file__, "--one", "reach-v3")
    assert [tuple(c[:4]) for c in children] == [one] * 6
    renders = [json.loads(c[4]) for c in children]
    assert [r["shadow_size"] for r in renders] == [None, 1024, 4096, 1024, 4096, None]  # each round in another order
    assert set(timed["ms_per_frame"]["reach-v3"]) == {"flat", "shadows", "shadows@4096"}
    assert all(ms > 0 for ms in timed["ms_per_frame"]["reach-v3"].values())
    assert timed["relative_to_flat"]["flat"] == 1.0 and timed["frames"] == 2 and timed["rounds"] == 2
    assert timed["settings"]["shadows"] == {"shadows": True, "reflections": False, "multisampling": False,
                                            "shadow_size": 1024}


def test_an_arms_config_changes_reach_rt1s_training_and_the_identity(monkeypatch):
    import argparse

    from metaworld_multitask import rt1_amp, study_identity

    args = argparse.Namespace(rt1_amp="off", rt1_args=["--policy.n_obs_steps=4", "--policy.use_state=true"])
    assert rt1_amp(args) == ("--policy.use_amp=false", "--policy.n_obs_steps=4", "--policy.use_state=true")
    assert study_identity({"rt1_args": ["--policy.use_state=true"]}) != study_identity({})
    assert study_identity({"rt1_args": []}) == study_identity({})  # results written before arms existed


def test_expert_success_counts_the_scripted_experts_solved_seeds(monkeypatch, capsys):
    import expert_success

    monkeypatch.setattr(sys, "argv", ["expert_success.py", "--task", "reach-v3", "--seeds=2", "--max-steps=150"])
    capsys.readouterr()
    expert_success.main()
    result = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert result["task"] == "reach-v3" and result["seeds"] == 2 and result["mujoco"].startswith("3.")
    assert result["expert_successes"] + len(result["failed_seeds"]) == 2 and result["expert_successes"] >= 1


def test_workspace_crop_projects_where_the_frame_shows_a_point(monkeypatch, capsys):
    # the goal dot of reach, rendered without shadows (so only the dot changes when it is hidden), sits
    # where workspace_crop's projection puts it in LeRobot's (flipped) frame
    import mujoco
    import numpy as np
    from lerobot.envs.metaworld import MetaworldEnv
    from metaworld_goal_view import camera
    from record_metaworld_demos import render_without_shadows
    from workspace_crop import main, pixel

    env = MetaworldEnv(task="reach-v3", obs_type="pixels_agent_pos")
    render_without_shadows(env)
    env.reset(seed=100_000)
    mw = env._env.unwrapped
    site = mw.model.site("goal").id
    mujoco.mj_forward(mw.model, mw.data)
    shown = np.flip(mw.render(), (0, 1)).astype(int)
    mw.model.site_rgba[site][3] = 0
    hidden = np.flip(mw.render(), (0, 1)).astype(int)
    env.close()
    rows, cols = np.nonzero(np.abs(shown - hidden).sum(-1) > 30)
    row, col = pixel(mw._target_pos, camera(mw, env.camera_name))
    assert abs(rows.mean() - row) < 2 and abs(cols.mean() - col) < 2
    monkeypatch.setattr(sys, "argv", ["workspace_crop.py", "--tasks", "reach-v3", "--seeds=1", "--max-steps=20"])
    capsys.readouterr()
    main()
    result = json.loads(capsys.readouterr().out.splitlines()[-1])
    top, left, size, _ = result["crop"]
    box = result["boxes"]["reach-v3"]
    assert top <= box[0] and left <= box[1] and box[2] <= top + size and box[3] <= left + size
    assert result["outside"] == [] and result["pixels_gained"] > 1


def test_each_render_is_the_same_in_recording_and_evaluation(tmp_path, monkeypatch):
    # --render NAME gives the recorder and metaworld_eval.py the same settings (the shadows arm's smaller
    # shadow map included), and a recording says which render it was made with
    sys.path.insert(0, str(EXAMPLES))
    import lerobot.scripts.lerobot_eval
    import metaworld_eval
    import record_metaworld_demos as rec
    from metaworld_multitask import RENDERS, SHADOW_MAP, recorded_render, render_flags

    monkeypatch.setattr(lerobot.scripts.lerobot_eval, "main", lambda: None)
    monkeypatch.setattr(sys, "argv", ["metaworld_eval.py"])  # (main sets it for lerobot-eval)
    for render, eval_flags in RENDERS.items():
        seen = {}
        monkeypatch.setattr(metaworld_eval, "patch_metaworld_env", lambda *a, seen=seen: seen.update(args=a))
        metaworld_eval.main(eval_flags)
        _, _, _, shadows, multisampling, reflections, shadow_size = seen["args"]
        assert render_flags(render) == {"shadows": shadows, "reflections": reflections,
                                        "multisampling": multisampling, "shadow_size": shadow_size}, render
    summary = rec.record(tmp_path / "shadows", ["reach-v3"], 1, 32, 150, 0, verbose=False, **render_flags("shadows"))
    assert summary["shadow_size"] == SHADOW_MAP and recorded_render(summary) == "shadows"
    assert recorded_render(rec.record(tmp_path / "flat", ["reach-v3"], 1, 32, 150, 0, verbose=False,
                                      **render_flags("flat"))) == "flat"
    with pytest.raises(ValueError, match=r"shadow_size.*1024"):  # never continued with another shadow map
        rec.record(tmp_path / "more", ["reach-v3"], 2, 32, 150, 0, verbose=False, extend=tmp_path / "shadows",
                   **{**render_flags("shadows"), "shadow_size": None})
