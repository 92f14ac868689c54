"""The rules that decide a session's outcome: a new policy's verdict over its trials
(confirmation against the old policy, Section 7-3) and which policy is handed over."""

from __future__ import annotations

from typing import Callable, NamedTuple, Sequence

import numpy as np


class Verdict(NamedTuple):
    """How a new policy did in its trials (:func:`judge_relearned`)."""

    success: bool  # solved the task; in a relearning session also :func:`relearn_success`
    cost: float  # mean total cost over its trials
    eligible: bool  # may replace the policy at hand (relearning: beat the old one in every trial's mean)


def handover_index(verdicts: Sequence[tuple[bool, float, bool]], relearning: bool = False) -> int | None:
    """Which policy goes into operation after a session; None: none (keep the policy at hand).

    ``verdicts``: (success, mean cost, eligible) of each new policy in order. The last
    success wins. Otherwise, in a first session (every policy eligible), the lowest-cost
    one: trial costs there range from a failed swing (~40) to a balance (~8). In a
    relearning session (``relearning``) only a policy that beat the old one over its trial
    and all its confirmation trials is eligible, so relearning never swaps the working
    controller for one measured worse, or measured once; among those the last one, learned
    from the most data at the new noise. Their means of at most 1 + ``confirm_trials``
    trials do not rank them (offline, cart-pole at σ = 0.04: the cheapest of five eligible
    policies, 10.4 over three trials, averaged 19.5 over 20, the last one 14.2).
    """
    solved = [i for i, v in enumerate(verdicts) if v[0]]
    if solved:
        return solved[-1]
    eligible = [i for i, v in enumerate(verdicts) if v[2]]
    if not eligible:
        return None
    return eligible[-1] if relearning else min(eligible, key=lambda i: verdicts[i][1])


def relearn_success(solved: bool | Sequence[bool], cost: float | Sequence[float], old_costs: Sequence[float]) -> bool:
    """Whether a relearned policy (Section 7-3) counts as a success, judged over its trials so
    far (its policy trial and any confirmation trials): it solved the task in every one, at a
    mean cost no more than the mean cost of the old policy's warm-start trials under the same
    (new) noise. Without warm-start trials this is just "solved"."""
    ok, costs = np.atleast_1d(solved).astype(bool), np.atleast_1d(cost).astype(float)
    return bool(ok.size and ok.all()) and (not old_costs or float(costs.mean()) <= float(np.mean(old_costs)))


def judge_relearned(run_trial: Callable[[str], tuple[bool, float]], old_costs: Sequence[float],
                    confirm_trials: int) -> Verdict:
    """Run a new policy's trial(s) and judge it.

    ``run_trial(kind)`` applies the policy once (kind ``"policy"``, then ``"confirm"``) and
    returns (solved, total cost). Outside a relearning session (no ``old_costs``) one trial
    decides. In a relearning session a policy whose trial cost no more than the old policy's
    mean warm-start cost repeats it up to ``confirm_trials`` times, stopping as soon as the
    mean rises above that cost: under heavy noise one trial cannot tell a reliable policy from
    a lucky one (σ = 0.04: 10-35 for the same policy). It is eligible if its mean stayed at or
    below the old cost through every repetition, and a success if it also solved the task in
    each (:func:`relearn_success`).
    """
    solved, costs = [], []
    kind = "policy"
    while True:
        ok, cost = run_trial(kind)
        solved.append(bool(ok))
        costs.append(float(cost))
        mean = float(np.mean(costs))
        if not old_costs:
            return Verdict(all(solved), mean, True)
        if mean > float(np.mean(old_costs)):
            return Verdict(False, mean, False)
        if len(costs) > int(confirm_trials):
            return Verdict(relearn_success(solved, costs, old_costs), mean, True)
        kind = "confirm"
