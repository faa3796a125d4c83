"""Two training runs of one MetaWorld study recipe side by side: how far a second run of the same command
moves each task, each difficulty group and the published score ("Avg", the mean of the group means).

    python studies/metaworld/compare_runs.py studies/metaworld/results/mt50 studies/metaworld/results/mt50/run2 \\
        --labels "run 1" "run 2" --out studies/metaworld/results/mt50/runs.md

Both ``results.json`` must report the same study (tasks, steps, batch size, seed, frames, evaluation
protocol, recording seeds); the evaluation seeds are then the same in both, so every episode can be
set beside its twin. Writes the table (``--out``) and the figures behind it (the same name, ``.json``).
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

from metaworld_multitask import (
    all_four_groups,
    difficulty_groups,
    group_success,
    mean_success,
    spearman,
    study_identity,
)
from paired import paired_episodes, sign_test

CLOSE = 0.1  # one episode in ten
FAR = 0.3  # three episodes in ten


def load_evaluation(results_dir: Path, policy: str, setting: str) -> tuple[dict, dict]:
    """``results_dir``'s results.json and its evaluation of ``policy`` in ``setting`` (task -> entry)."""
    path = results_dir / "results.json"
    if not path.exists():
        raise SystemExit(f"compare_runs.py: error: no {path}")
    results = json.loads(path.read_text())
    evals = results.get("policies", {}).get(policy, {}).get("eval", {}).get(setting)
    missing = [t for t in results["tasks"] if t not in (evals or {})]
    if missing:
        raise SystemExit(f"compare_runs.py: error: {path} has no {policy}/{setting} evaluation of "
                         f"{len(missing)} of its {len(results['tasks'])} tasks (first: {missing[0]})")
    return results, evals


def compare(a: dict, evals_a: dict, b: dict, evals_b: dict) -> dict:
    """The two evaluations' group scores, their differences, how their episodes pair up, seed by seed, and
    the checks both runs report.

    ``a`` / ``b``: results.json of the same study; ``evals_*``: task -> {"success", "seeds", "successes"}.
    """
    ia, ib = study_identity(a), study_identity(b)
    differ = [k for k in ia if ia[k] != ib[k]]
    if differ:
        raise ValueError(f"the two runs are not the same study: they differ in {differ}")
    tasks = a["tasks"]
    for task in tasks:
        if evals_a[task]["seeds"] != evals_b[task]["seeds"]:
            raise ValueError(f"{task}: evaluated on seeds {evals_a[task]['seeds']} in one run and "
                             f"{evals_b[task]['seeds']} in the other")
    groups = difficulty_groups(tasks)
    scores = []
    for evals in (evals_a, evals_b):
        scored = group_success(evals, groups)
        scores.append({**scored["groups"], "group_mean": scored["group_mean"], "pooled": mean_success(evals, tasks)})
    per_task = {t: [evals_a[t]["success"], evals_b[t]["success"]] for t in tasks}
    first_only, second_only = paired_episodes(evals_a, evals_b, tasks)
    total = sum(len(evals_a[t]["successes"]) for t in tasks)
    diffs = [y - x for x, y in per_task.values()]
    return {
        "scores": scores,
        "tasks": per_task,
        "episodes": {"same": total - first_only - second_only, "first_only": first_only,
                     "second_only": second_only, "total": total, "sign_test_p": sign_test(first_only, second_only)},
        "task_difference_sd": statistics.pstdev(diffs),
        "close": [t for t, d in zip(tasks, diffs, strict=True) if abs(d) <= CLOSE + 1e-9],
        "far": [t for t, d in zip(tasks, diffs, strict=True) if abs(d) >= FAR - 1e-9],
        "spearman": spearman(*zip(*per_task.values(), strict=True)),
        "checks": paired_checks(a, b),
    }


# each closed-loop check of the study: its key in results.json, what names one, its two arms
CHECKS = {"language_swap": ("env_task", "right", "wrong", "told its own instruction / the opposite task's"),
          "seen_vs_unseen": ("task", "seen", "unseen", "demonstration seeds / unseen seeds"),
          "paraphrase": ("task", "own", "paraphrase", "its own words / a paraphrase never in training")}


def paired_checks(a: dict, b: dict) -> list[list]:
    """[check, task, (run a's two success rates), (run b's)] of every check both runs report."""
    rows = []
    for kind, (name, first, second, _) in CHECKS.items():
        theirs = {c[name]: c for c in b.get(kind, [])}
        rows += [[kind, c[name], [c[first]["success"], c[second]["success"]],
                  [theirs[c[name]][first]["success"], theirs[c[name]][second]["success"]]]
                 for c in a.get(kind, []) if c[name] in theirs]
    return rows


def report(comparison: dict, labels: list[str], results: dict) -> list[str]:
    """runs.md's lines: the score table, then how the tasks and episodes of the two runs agree."""
    pct = lambda v: "" if v is None else f"{100 * v:.1f}%"  # noqa: E731
    diff = lambda x, y: "" if None in (x, y) else f"{100 * (y - x):+.1f}"  # noqa: E731
    groups = difficulty_groups(results["tasks"])
    ev = results["eval"]
    lines = [f"# {labels[0]} against {labels[1]}", "",
             f"Two training runs of one command: the same {len(results['tasks'])} tasks and demonstrations "
             f"(recording seeds), {results['steps']} steps, batch {results['batch_size']}, seed {results['seed']}, "
             f"frames {results['size']}x{results['size']}; each evaluated on the same {ev['episodes']} seeds a task "
             f"from {ev['first_seed']}, episodes capped at {ev['max_steps']} steps.", "",
             f"| | {labels[0]} | {labels[1]} | difference (points) |", "|---|---|---|---|"]
    a, b = comparison["scores"]
    rows = [(f"{g.replace('_', ' ')} ({len(m)} tasks)", g) for g, m in groups.items()]
    if all_four_groups(groups):
        rows.append(("**Avg (mean of the group scores, as published)**", "group_mean"))
    rows.append(("mean over tasks (pooled)", "pooled"))
    lines += [f"| {name} | {pct(a[k])} | {pct(b[k])} | {diff(a[k], b[k])} |" for name, k in rows]
    if all_four_groups(groups):
        both, apart = (a["group_mean"] + b["group_mean"]) / 2, abs(b["group_mean"] - a["group_mean"])
        lines += ["", f"Both runs together: Avg {pct(both)}, the two runs {100 * apart:.1f} points apart."]
    per_task, n = comparison["tasks"], len(comparison["tasks"])
    far = ", ".join(f"{t} ({pct(x)} -> {pct(y)})" for t, (x, y) in per_task.items() if t in comparison["far"])
    episodes = comparison["episodes"]
    rho = comparison["spearman"]
    lines += ["", f"Per task: {len(comparison['close'])} of {n} tasks within one episode in ten of each other; "
                  f"{len(comparison['far'])} three or more episodes apart" + (f": {far}." if far else "."),
              f"The tasks' differences have a standard deviation of {100 * comparison['task_difference_sd']:.1f} "
              "points" + (f"; the rank correlation of the two runs' task scores (Spearman) is {rho:.2f}." if rho is
                          not None else "."),
              f"Episode by episode (same task, same seed): {episodes['same']} of {episodes['total']} end the same "
              f"way; {episodes['first_only']} are solved by {labels[0]} alone, {episodes['second_only']} by "
              f"{labels[1]} alone (two-sided sign test on them: p = {episodes['sign_test_p']:.2g}).",
              ""]
    if comparison["checks"]:
        lines += [f"| check | task | {labels[0]} | {labels[1]} |", "|---|---|---|---|"]
        lines += [f"| {kind.replace('_', ' ')}: {CHECKS[kind][3]} | {task} | {pct(x[0])} / {pct(x[1])} | "
                  f"{pct(y[0])} / {pct(y[1])} |" for kind, task, x, y in comparison["checks"]]
        lines.append("")
    lines += [f"| task | {labels[0]} | {labels[1]} |", "|---|---|---|"]
    lines += [f"| {t} | {pct(x)} | {pct(y)} |" for t, (x, y) in per_task.items()]
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("first", type=Path, help="the first run's results folder (its results.json)")
    parser.add_argument("second", type=Path, help="the second run's results folder")
    parser.add_argument("--labels", nargs=2, default=None, help="the runs' names in the table (default: the folders)")
    parser.add_argument("--policy", default="rt1")
    parser.add_argument("--setting", default="default", help="the evaluation setting compared")
    parser.add_argument("--out", type=Path, required=True, help="the table (markdown); the figures go beside it")
    args = parser.parse_args()
    a, evals_a = load_evaluation(args.first, args.policy, args.setting)
    b, evals_b = load_evaluation(args.second, args.policy, args.setting)
    try:
        comparison = compare(a, evals_a, b, evals_b)
    except ValueError as e:
        raise SystemExit(f"compare_runs.py: error: {args.first} and {args.second}: {e}") from None
    labels = args.labels or [str(args.first), str(args.second)]
    args.out.write_text("\n".join(report(comparison, labels, a)) + "\n")
    args.out.with_suffix(".json").write_text(json.dumps({"runs": [str(args.first), str(args.second)],
                                                         "labels": labels, **comparison}, indent=1) + "\n")
    print(f"wrote {args.out} and {args.out.with_suffix('.json')}")


if __name__ == "__main__":
    main()
