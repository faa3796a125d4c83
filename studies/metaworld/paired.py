"""Two policies evaluated on the same seeds: the episodes one solved and the other did not, and the sign test."""

from __future__ import annotations

import math


def paired_episodes(first: dict, second: dict, tasks: list[str]) -> tuple[int, int]:
    """Episodes (same task, same seed) ``first`` solved and ``second`` did not, and the reverse; ``first`` and
    ``second``: task -> an evaluation's {"seeds", "successes"}. Evaluations on other seeds are an error."""
    wins = losses = 0
    for task in tasks:
        if first[task]["seeds"] != second[task]["seeds"]:
            raise ValueError(f"{task} was evaluated on seeds {first[task]['seeds'][:3]}... in one and "
                             f"{second[task]['seeds'][:3]}... in the other: a paired comparison needs the same seeds")
        for ours, theirs in zip(first[task]["successes"], second[task]["successes"], strict=True):
            wins += ours and not theirs
            losses += theirs and not ours
    return wins, losses


def sign_test(wins: int, losses: int) -> float:
    """Two-sided exact sign test of ``wins`` against ``losses`` (ties left out): the probability, with either
    side equally likely, of a split at least this uneven."""
    n = wins + losses
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, k) for k in range(min(wins, losses) + 1)) / 2**n
    return min(1.0, 2 * tail)
