"""MT50, round 2: the recipe chosen by ablation on 16 tasks, one arm at a time (``results/mt50/round2/``).

    MUJOCO_GL=egl HF_HUB_OFFLINE=1 python studies/metaworld/round2.py     # every arm, stage by stage
    python studies/metaworld/round2.py --table-only                       # only rewrite the arms table

Each arm is ``metaworld_multitask.py`` with the common part (``COMMON``) and the arm's flags (``ARMS``), cached
under ``--cache``/ARM and run one stage at a time (record, train, eval; training in legs, ``leg_steps``, so that
no stage takes more than ~2.5 h). Every stage is resumable, and a finished one is not redone, so the same
command continues wherever a run stopped; a finished arm (its committed ``results.json`` reports every task's
evaluation) is not run again on a machine without its cache, but its recording is made again while another arm
still needs it (``history`` and ``state`` train on ``base``'s). The arms table
(``arms.md``, ``arms.json``) is rewritten after every stage, from the arms' own ``results.json``.

The verdict on an arm, against ``base``: it **pays** when its mean success over the 16 tasks beats base's by
more than the noise floor and the paired episodes (same task, same seed) favour it in a two-sided sign test
(p < 0.05). It **hurts** when the same holds the other way, and otherwise there is **no clear change**. The
noise floor is how far round 1's two runs of one command differ on these 16 tasks (``ROUND1``): one training
run per arm cannot resolve less. ``size128`` runs only after ``crop`` pays, unless ``--arms`` names it.

Once every arm has its verdict, the same command goes on to **the full run** (``--full-steps``; 0 skips it):
all fifty tasks with the recipe (``recipe``: base's flags with those of every arm that pays, but the labelled
"RT-1 + state"), trained longer under a cosine learning rate, evaluated as published (10 unseen seeds a task),
then the checks (paraphrases, language swaps, seen vs unseen seeds, the held-out fit and the demonstrations'
own configurations), then the hard and very-hard groups on 20 seeds into a folder of their own. With round
1's recording settings it trains on a copy of the MT50 recording (``MT50_RECORDING``) when that is there;
otherwise it records its own, the first 25 tasks in a stage of their own.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from lerobot.envs.metaworld import DIFFICULTY_TO_TASKS

sys.path.insert(0, str(Path(__file__).parent))
from metaworld_multitask import EXAMPLES, REPO, TASK_SETS, study_parser  # noqa: E402
from paired import paired_episodes, sign_test  # noqa: E402

sys.path.insert(0, str(EXAMPLES))
from lerobot_outputs import cli  # noqa: E402

GROUPS = {  # the subset: LeRobot's 11 hard and very-hard tasks, and five medium tasks whose expert grasps
    "hard": list(DIFFICULTY_TO_TASKS["hard"]),
    "very_hard": list(DIFFICULTY_TO_TASKS["very_hard"]),
    "medium (5 of 11)": ["basketball-v3", "bin-picking-v3", "coffee-pull-v3", "peg-insert-side-v3", "sweep-v3"],
}
SUBSET = [t for members in GROUPS.values() for t in members]
SHARED = ["--config", str(REPO / "configs/metaworld_mt50.json"), "--episodes", "50", "--record-max-steps", "500",
          "--eval-max-steps", "500", "--eval-first-seed", "100000", "--policies", "rt1", "--eval-jobs", "2",
          "--act-check", "assembly-v3",
          "--rt1-amp", "off"]  # the arms' and the full run's; float32 on any CPU, as base trained (Zen 3: no bf16)
COMMON = [*SHARED, "--eval-episodes", "20"]  # every arm's
ARM_STEPS = 10_000  # every arm's training
LEG_STEPS = 10_000  # a training leg of the config's frames at 96 px: 83 min here, so a stage stays under 2.5 h
CONFIG_FRAMES = json.loads((REPO / "configs/metaworld_mt50.json").read_text())["policy"]["n_obs_steps"]
ARMS = {  # name -> (what changes, its flags on top of COMMON, whose recording it trains on)
    "base": ("round 1's recipe (`--render flat`)", ["--render", "flat"], "base"),
    "shadows": ("shadows on (1024-texel map; reflections and multisampling off)", ["--render", "shadows"], "shadows"),
    "noise": ("DART: held Gaussian noise on the executed commands while recording",
              ["--render", "flat", "--record-noise", "0.1", "--record-noise-hold", "4"], "noise"),
    "history": ("4 frames, 2 steps apart", ["--render", "flat", "--rt1-arg=--policy.n_obs_steps=4",
                                            "--rt1-arg=--policy.history_stride=2"], "base"),
    "state": ('"RT-1 + state": the robot state as a token', ["--render", "flat", "--rt1-arg=--policy.use_state=true"],
              "base"),
    "crop": ("the workspace cropped before the resize (1.38x its pixels)",
             ["--render", "flat", "--crop", "105", "120", "348", "348"], "crop"),
    "size128": ("128x128 frames (1.78x the pixels)", ["--render", "flat", "--size", "128"], "size128"),
}
AFTER = {"size128": "crop"}  # an arm that runs only once the other one pays
STAGES = ["record", "train", "eval"]
ROUND1 = [Path(__file__).parent / "results/mt50/results.json", Path(__file__).parent / "results/mt50/run2/results.json"]
SIGNIFICANT = 0.05
LABELLED = {"state"}  # reported as its own arm, never folded into RT-1's recipe
RECORDING_OPTIONS = {"--render", "--record-noise", "--record-noise-hold", "--crop", "--size"}
MT50_RECORDING = Path.home() / ".cache/lerobot_rt1/mt50/dataset"  # round 1's protocol (`--render flat`), finished
FULL_STEPS = 60_000
FULL_STAGES = ["record", "train", "eval", "checks", "hard_20_seeds"]
FIRST_TASKS = 25  # the full run's own recording: its first 25 tasks a stage of their own (~1.8 h flat here)
PARAPHRASES = ["drawer-open-v3=pull the drawer out", "button-press-topdown-v3=push the button down from above",
               "window-close-v3=slide the window shut"]  # round 1's run 2


def arm_command(arm: str, cache: Path, results: Path, until: str, steps: int = ARM_STEPS) -> list[str]:
    """``metaworld_multitask.py``'s arguments for one stage of ``arm`` (a training leg: to ``steps``)."""
    _, flags, recording = ARMS[arm]
    extend = [] if recording == arm else ["--extend-recording", str(cache / recording / "dataset")]
    return ["--tasks", *SUBSET, "--out", str(cache / arm), "--results", str(results / arm), *COMMON, *flags,
            *extend, "--steps", str(steps), "--until", until]


def leg_steps(flags: list[str]) -> int:
    """Steps of one training leg under ``flags``: ``LEG_STEPS``, fewer in proportion to what a sample costs
    beyond the config's (its frames, and their pixels under ``--size``), in whole thousands."""
    opts = options(flags)
    frames = int(opts.get("--rt1-arg=--policy.n_obs_steps", [f"={CONFIG_FRAMES}"])[0].rsplit("=", 1)[1])
    size = int(opts.get("--size", ["--size", "96"])[1])
    cost = frames / CONFIG_FRAMES * (size / 96) ** 2
    return max(1000, int(LEG_STEPS / cost) // 1000 * 1000)


def legs(steps: int, leg: int) -> list[int]:
    """The step each training leg ends at: every ``leg`` steps, the last at ``steps``."""
    return [*range(leg, steps, leg), steps]


def options(flags: list[str]) -> dict[str, list[str]]:
    """``flags`` as {option: its tokens}; each ``--rt1-arg=--policy.FIELD=...`` is keyed by its field, so arms
    that change different config fields add up."""
    out: dict[str, list[str]] = {}
    for token in flags:
        if token.startswith("--"):
            key = token.rsplit("=", 1)[0] if token.startswith("--rt1-arg=") else token
            out[key] = [token]
        else:
            out[key].append(token)
    return out


def recipe(table: dict) -> tuple[list[str], list[str]] | str:
    """The full run's flags and the arms they come from: base's flags, changed by those of every arm that pays
    (``LABELLED`` arms aside); or, while an arm has no verdict yet, why the full run waits."""
    arms = table["arms"]

    def decided(arm: str) -> bool:
        row = arms.get(arm, {})
        if arm == "base":
            return "mean" in row
        after = arms.get(AFTER.get(arm, ""), {})  # (an arm that waits on one scored that does not pay never runs)
        return "verdict" in row or "verdict" in after and after["verdict"] != "pays"

    undecided = [arm for arm in ARMS if arm not in LABELLED and not decided(arm)]
    if undecided:
        return f"the full run waits until every arm is scored (not yet: {', '.join(undecided)})"
    base = options(ARMS["base"][1])
    flags, paying = dict(base), []
    for arm in ARMS:
        if arm not in LABELLED and arms.get(arm, {}).get("verdict") == "pays":
            paying.append(arm)
            flags.update({k: v for k, v in options(ARMS[arm][1]).items() if base.get(k) != v})
    return [token for tokens in flags.values() for token in tokens], paying


def copies_mt50_recording(flags: list[str], mt50_recording: Path | None = None) -> bool:
    """Whether the full run with the recipe ``flags`` trains on a copy of the finished MT50 recording
    (``MT50_RECORDING``): its recording settings are base's, and that recording is there."""
    mt50_recording = mt50_recording or MT50_RECORDING
    return {k: v for k, v in options(flags).items() if k in RECORDING_OPTIONS} == {
        k: v for k, v in options(ARMS["base"][1]).items() if k in RECORDING_OPTIONS} and (
        mt50_recording / "recording_summary.json").exists()


def first_tasks_command(flags: list[str], cache: Path) -> list[str]:
    """``metaworld_multitask.py``'s arguments that record the first ``FIRST_TASKS`` of the fifty tasks with the
    recipe ``flags``, in a stage before the full run's own recording, which starts from a copy of it and
    records the rest (so that neither takes more than ~2.5 h). Its results stay in the cache."""
    out = cache / "full_first_tasks"
    return ["--tasks", *TASK_SETS["mt50"][:FIRST_TASKS], "--out", str(out), "--results", str(out / "results"),
            *SHARED, *flags, "--act-check", "", "--steps", "1", "--until", "record"]


def full_command(flags: list[str], cache: Path, results: Path, stage: str, steps: int,
                 mt50_recording: Path | None = None, leg_end: int | None = None) -> list[str]:
    """``metaworld_multitask.py``'s arguments for one stage of the full run with the recipe ``flags``: all fifty
    tasks, ``steps`` steps under a cosine learning rate (1000 warm-up steps, down to 0.1x over the whole run;
    a training leg stops at ``leg_end``), 10 unseen seeds a task; the stage ``hard_20_seeds`` evaluates the
    hard and very-hard groups on 20 into ``results``/full_hard_20_seeds. The recording is a copy of the
    finished MT50 recording (``copies_mt50_recording``), or its own, from a copy of ``first_tasks_command``'s."""
    extend = ["--extend-recording", str(mt50_recording or MT50_RECORDING) if copies_mt50_recording(
        flags, mt50_recording) else str(cache / "full_first_tasks/dataset")]
    schedule = [f"--rt1-arg=--policy.{field}={value}" for field, value in (
        ("optimizer_schedule", "cosine"), ("scheduler_warmup_steps", 1000), ("scheduler_decay_steps", steps),
        ("scheduler_final_lr_ratio", 0.1))]
    folder, evaluation = "full", ["--eval-episodes", "10"]
    if stage == "hard_20_seeds":
        folder, evaluation = "full_hard_20_seeds", ["--eval-episodes", "20", "--eval-groups", "hard", "very_hard"]
    checks = ["--seen-configs", "10", "--heldout-demos", "2", "--fit-every", "10000", "--paraphrase", *PARAPHRASES]
    return ["--tasks", "mt50", "--out", str(cache / "full"), "--results", str(results / folder), *SHARED, *flags,
            *extend, "--steps", str(leg_end or steps), "--save-every", "1000", *schedule, *evaluation, *checks,
            "--until", "eval" if stage == "hard_20_seeds" else stage]


def subset_evals(results: dict) -> dict | None:
    """RT-1's evaluation of every subset task ({task: entry}) in a study's results, or None before it is done."""
    evals = results.get("policies", {}).get("rt1", {}).get("eval", {}).get("default", {})
    return evals if all(t in evals for t in SUBSET) else None


def mean(values: list[float]) -> float:
    return sum(values) / len(values)


def noise_floor(paths: list[Path] = ROUND1) -> float:
    """How far round 1's two runs of one command differ in mean success over the subset (10 seeds a task)."""
    means = []
    for path in paths:
        evals = subset_evals(json.loads(path.read_text()))
        if evals is None:
            raise SystemExit(f"round2.py: error: {path} lacks RT-1's evaluation of a subset task")
        means.append(mean([evals[t]["success"] for t in SUBSET]))
    return abs(means[0] - means[1])


def score_arm(evals: dict, base: dict | None, floor: float) -> dict:
    """An arm's means (subset, each group, each task) and, beside ``base``'s evaluation, its paired episodes,
    sign test and verdict."""
    row = {"mean": mean([evals[t]["success"] for t in SUBSET]),
           "groups": {g: mean([evals[t]["success"] for t in members]) for g, members in GROUPS.items()},
           "tasks": {t: evals[t]["success"] for t in SUBSET}, "episodes": sum(evals[t]["episodes"] for t in SUBSET)}
    if base is None:
        return row
    try:
        wins, losses = paired_episodes(evals, base, SUBSET)
    except ValueError as error:
        raise SystemExit(f"round2.py: error: an arm and base: {error}") from None
    change = row["mean"] - mean([base[t]["success"] for t in SUBSET])
    p = sign_test(wins, losses)
    verdict = "no clear change"
    if abs(change) > floor and p < SIGNIFICANT:
        verdict = "pays" if change > 0 else "hurts"
    return {**row, "change": change, "won": wins, "lost": losses, "p": p, "verdict": verdict}


def arm_cost(results: dict) -> dict:
    """Hours of the arm's recording (0 for one copied from another arm), training and evaluations (summed)."""
    recording = results.get("recording", {})
    own = recording.get("wall_s", 0.0) - recording.get("extends", {}).get("wall_s", 0.0)
    evals = results.get("policies", {}).get("rt1", {}).get("eval", {}).get("default", {})
    return {"record_h": own / 3600, "train_h": results.get("wall_s", {}).get("train", {}).get("rt1", 0.0) / 3600,
            "eval_h": sum(e.get("wall_s", 0.0) for e in evals.values()) / 3600}


def arms_table(results_dir: Path, floor: float) -> dict:
    """Every arm's row, from ``results_dir``/ARM/results.json where it exists; pending arms say which stage."""
    arms, base = {}, None
    for arm in ARMS:
        path = results_dir / arm / "results.json"
        if not path.exists():
            continue
        results = json.loads(path.read_text())
        evals = subset_evals(results)
        done = "eval" if evals else "train" if results.get("policies", {}).get("rt1") else "record"
        if done == "train" and results.get("steps", ARM_STEPS) < ARM_STEPS:  # a leg of it
            done = f"train to {results.get('steps'):,} of {ARM_STEPS:,} steps"
        row = {"stage_done": done, "cost": arm_cost(results), "hosts": results.get("hosts", {})}
        if evals:
            row.update(score_arm(evals, base if arm != "base" else None, floor))
            if arm == "base":
                base = evals
        arms[arm] = row
    for arm, row in arms.items():
        if "change" in row:
            row.update(per_extra_hour(arm, arms))
    return {"noise_floor": floor, "significance": SIGNIFICANT, "tasks": SUBSET, "arms": arms}


def making_h(arm: str, arms: dict) -> float:
    """Hours that make ``arm``'s policy: its recording's (a copied one counts as the arm that recorded it) and
    its training's. (Evaluation is left out: it measures, and a better policy ends its episodes sooner.)"""
    return arms[ARMS[arm][2]]["cost"]["record_h"] + arms[arm]["cost"]["train_h"]


def making_hosts(arm: str, arms: dict) -> tuple[str | None, str | None]:
    """The machines that made ``arm``'s recording and did its training (None: not recorded)."""
    return arms[ARMS[arm][2]]["hosts"].get("record"), arms[arm]["hosts"].get("train/rt1")


def per_extra_hour(arm: str, arms: dict) -> dict:
    """What ``arm`` costs beyond base to make (``making_h``) and, where that is more than a tenth of base's, its
    change in points per extra hour: whether a dearer recipe (a larger frame, shadows) pays for its CPU-hours.
    Hours compare only where one machine made both (hosts ``differ`` otherwise: hosts differ ~2x)."""
    if ARMS[arm][2] not in arms:
        return {}
    ours, theirs = making_hosts(arm, arms), making_hosts("base", arms)
    if None in ours or ours != theirs:
        return {"hosts_differ": True}
    extra = making_h(arm, arms) - making_h("base", arms)
    dear = extra > 0.1 * making_h("base", arms)
    return {"extra_h": extra, "points_per_extra_h": 100 * arms[arm]["change"] / extra if dear else None}


def pct(x: float) -> str:
    return f"{100 * x:.1f}"


def write_table(table: dict, results_dir: Path) -> None:
    results_dir.mkdir(parents=True, exist_ok=True)
    (results_dir / "arms.json").write_text(json.dumps(table, indent=1))
    arms = table["arms"]
    lines = ["# MT50 round 2: the arms", "",
             f"RT-1 on 16 tasks, 10,000 steps, each arm evaluated on 20 unseen seeds a task (the same seeds in every "
             f"arm). Verdict against `base`: the 16-task mean moves by more than {pct(table['noise_floor'])} points "
             f"(round 1's two runs of one command, on these tasks) and the paired episodes favour it in a sign test "
             f"(p < {table['significance']}). An arm's evaluation hours add up its tasks' evaluations, which ran "
             f"{COMMON[COMMON.index('--eval-jobs') + 1]} at a time.", "",
             "| arm | what changes | 16 tasks | " + " | ".join(GROUPS) + " | vs base | episodes won / lost | p "
             "| verdict | record / train / eval (h) | extra h to make, points per extra h |",
             "|---|---|---|" + "---|" * len(GROUPS) + "---|---|---|---|---|---|"]
    for arm, row in arms.items():
        cost = " / ".join(f"{row['cost'][k]:.1f}" for k in ("record_h", "train_h", "eval_h"))
        if "mean" not in row:
            lines.append(f"| `{arm}` | {ARMS[arm][0]} | {row['stage_done']} done | " + "| " * len(GROUPS)
                         + f"| | | | {cost} | |")
            continue
        groups = " | ".join(pct(row["groups"][g]) for g in GROUPS)
        if "change" in row:
            versus = (f"{100 * row['change']:+.1f} | {row['won']} / {row['lost']} | {row['p']:.3f} | "
                      f"**{row['verdict']}**")
        else:
            versus = "- | - | - | the reference" if arm == "base" else "- | - | - | base not evaluated yet"
        dearer = "- (base was made on another machine)" if row.get("hosts_differ") else ""
        if "extra_h" in row:
            rate = row["points_per_extra_h"]
            dearer = f"{row['extra_h']:+.1f}, " + (f"{rate:+.1f}" if rate is not None else "- (within a tenth)")
        lines.append(f"| `{arm}` | {ARMS[arm][0]} | {pct(row['mean'])} | {groups} | {versus} | {cost} | {dearer} |")
    if arms:
        lines += ["", "The machines that made each arm (hours compare only within one):", ""]
        lines += [f"- `{arm}`: " + "; ".join(f"{what}: {host or 'not noted'}" for what, host in zip(
            ("recording", "training"), making_hosts(arm, arms), strict=True)) for arm in arms if ARMS[arm][2] in arms]
    scored = [arm for arm, row in arms.items() if "tasks" in row]
    if scored:
        lines += ["", "Success by task (%):", "", "| task | " + " | ".join(f"`{a}`" for a in scored) + " |",
                  "|---|" + "---|" * len(scored)]
        lines += [f"| {t} | " + " | ".join(pct(arms[a]["tasks"][t]) for a in scored) + " |" for t in SUBSET]
    full = table.get("full")
    if full:
        lines += ["", "## The full run", ""]
        if "waits" in full:
            lines.append(f"Not started: {full['waits']}.")
        else:
            came = ", ".join(f"`{a}`" for a in full["arms"]) or "none (base's recipe)"
            lines.append(f"All fifty tasks, {full['steps']:,} steps, with the flags `{' '.join(full['flags'])}`; the "
                         f"arms that paid: {came}. Results in [full/](full/results.md) (10 unseen seeds a task, as "
                         f"published) and [full_hard_20_seeds/](full_hard_20_seeds/results.md).")
    (results_dir / "arms.md").write_text("\n".join(lines) + "\n")


def with_full(table: dict, steps: int) -> dict:
    """``table`` with its ``full`` entry: the full run's recipe, or why it waits (none with ``steps`` 0)."""
    if steps:
        found = recipe(table)
        table["full"] = {"waits": found} if isinstance(found, str) else {"flags": found[0], "arms": found[1],
                                                                         "steps": steps}
    return table


def waits(arm: str, asked: list[str] | None, table: dict) -> str | None:
    """Why ``arm`` does not run now (its condition in ``AFTER`` does not hold yet), or None; an arm named in
    ``--arms`` always runs."""
    if arm not in AFTER or asked:
        return None
    verdict = table["arms"].get(AFTER[arm], {}).get("verdict")
    return None if verdict == "pays" else f"{arm} runs once {AFTER[arm]} pays ({AFTER[arm]}: {verdict or 'not scored'})"


def scored_here(arm: str, results_dir: Path) -> bool:
    """Whether ``results_dir``/ARM/results.json reports ``arm``'s evaluation of every subset task after its
    ``ARM_STEPS`` steps: the arm is finished, whatever the cache still holds."""
    path = results_dir / arm / "results.json"
    if not path.exists():
        return False
    results = json.loads(path.read_text())
    return results.get("steps", ARM_STEPS) == ARM_STEPS and subset_evals(results) is not None


def reported(arm: str, stage: str, results_dir: Path) -> bool:
    """Whether the chain skips ``arm``'s ``stage`` because its committed results already report it: every stage
    of a finished arm (``scored_here``), but a recording while an arm still to finish trains on it. So a
    machine without the cache (a new one) records again only what is still needed, and trains and evaluates
    no finished arm again."""
    if not scored_here(arm, results_dir):
        return False
    return stage != "record" or all(scored_here(other, results_dir) for other, (_, _, recording) in ARMS.items()
                                    if recording == arm)


def run_stage(command: list[str], log: Path, print_only: bool) -> bool:
    """Run one stage's ``metaworld_multitask.py`` ``command`` (checked against the study's parser first, so a
    bad command fails before anything runs), or only print it; True when it ran. Its output is added to
    ``log``.log under a line with the time, after that of the earlier runs: a stage that was finished when the
    chain started again says so there, below the log of the run that did the work."""
    study_parser().parse_args(command)
    script = str(Path(__file__).parent / "metaworld_multitask.py")
    if print_only:
        print("python " + script + " " + " ".join(command), flush=True)
        return False
    log.parent.mkdir(parents=True, exist_ok=True)
    run, kept = log.with_name(log.name + ".running.log"), log.with_name(log.name + ".log")
    try:
        cli("python", script, *command, log=run, echo=True)
    except SystemExit as failed:  # its message names the log: the one that is kept
        raise SystemExit(str(failed).replace(str(run), str(kept))) from None
    finally:
        with kept.open("ab") as out:
            out.write(f"===== {time.strftime('%Y-%m-%d %H:%M:%S')}\n".encode())
            if run.exists():
                out.write(run.read_bytes())
                run.unlink()
    return True


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--arms", nargs="+", choices=list(ARMS), help="the arms to run (default: all, in order)")
    parser.add_argument("--until", choices=STAGES, default="eval", help="the last stage of each arm")
    parser.add_argument("--cache", type=Path, default=Path.home() / ".cache/lerobot_rt1/mt50_round2")
    parser.add_argument("--results", type=Path, default=Path(__file__).parent / "results/mt50/round2")
    parser.add_argument("--table-only", action="store_true", help="rewrite the arms table and stop")
    parser.add_argument("--print-only", action="store_true", help="print the arms' commands and stop (writes nothing)")
    parser.add_argument("--full-steps", type=int, default=FULL_STEPS,
                        help="training steps of the full run, which follows the arms' verdicts (0: no full run)")
    args = parser.parse_args()

    floor = noise_floor()
    table = with_full(arms_table(args.results, floor), args.full_steps)
    if not args.print_only:
        write_table(table, args.results)
    if args.table_only:
        return
    for arm in [a for a in ARMS if a in (args.arms or ARMS)]:
        reason = waits(arm, args.arms, table)
        if reason:
            print(reason, flush=True)
            continue
        for stage in STAGES[: STAGES.index(args.until) + 1]:
            ends = legs(ARM_STEPS, leg_steps(ARMS[arm][1])) if stage == "train" else [ARM_STEPS]
            for end in ends:
                name = stage if end == ARM_STEPS else f"{stage}_{end}"
                if reported(arm, stage, args.results):
                    print(f"{arm} {name}: reported in {args.results / arm / 'results.json'}; not run again",
                          flush=True)
                    continue
                if not run_stage(arm_command(arm, args.cache, args.results, stage, end), args.cache / arm / name,
                                 args.print_only):
                    continue
                table = with_full(arms_table(args.results, floor), args.full_steps)
                write_table(table, args.results)
    if not args.full_steps or args.until != "eval":
        return
    if "waits" in table["full"]:
        print(table["full"]["waits"], flush=True)
        return
    flags, total = table["full"]["flags"], args.full_steps
    if not copies_mt50_recording(flags):
        run_stage(first_tasks_command(flags, args.cache), args.cache / "full" / "record_first_tasks", args.print_only)
    for stage in FULL_STAGES:
        for end in legs(total, leg_steps(flags)) if stage == "train" else [total]:
            name = stage if end == total else f"{stage}_{end}"
            run_stage(full_command(flags, args.cache, args.results, stage, total, leg_end=end),
                      args.cache / "full" / name, args.print_only)


if __name__ == "__main__":
    main()
