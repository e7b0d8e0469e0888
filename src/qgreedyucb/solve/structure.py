"""Structure of the optimal scheduler, checked exactly: is it monotone in the queue length
(for each channel and arrival state) and in the channel gain?

The check never assumes monotonicity. It looks at the states that some policy reaches from
the start (others never matter), and from the optimal bias ``h`` (policy iteration) finds
each one's set of optimal actions, those within ``tol`` of
``max_a r(s, a) + sum_s' p(s' | s, a) h(s')``: a policy that picks from these sets satisfies
the optimality equation in every state, so it is optimal from every start. It then asks two
questions, each answered exactly:

- does the policy the solver returned have the property;
- does *some* such optimal policy have it? Walking along the queue (or up the gains),
  taking the smallest optimal action not below the last one finds a monotone choice
  whenever one exists; where none exists, the first state where the walk gets stuck is the
  counterexample.

What "no" does not say: a policy may leave these sets in states it visits only finitely
often and keep the optimal gain, so a system without a monotone optimal policy in this
sense can still have a monotone policy of the optimal gain. (The tests check their known
counterexamples against every monotone policy's exact gain.)
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..mdp import TabularMDP
from .graph import reachable_states
from .pi import policy_iteration
from .result import Solution


def optimal_action_sets(mdp: TabularMDP, bias: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """(S, A) bool: the actions that attain the optimality equation's max (within ``tol``,
    relative)."""
    q = np.where(mdp.valid, mdp.reward + mdp.expected(bias), -np.inf)
    best = q.max(axis=1, keepdims=True)
    return mdp.valid & (q >= best - tol * (1.0 + np.abs(best)))


def _walk(sets: np.ndarray, keep: np.ndarray) -> int:
    """Index along ``sets`` ((n, A) bool) where no nondecreasing choice can go on, or -1
    (rows where ``keep`` is False are passed over)."""
    floor = 0
    for i, row in enumerate(sets):
        if not keep[i]:
            continue
        ok = np.flatnonzero(row[floor:])
        if ok.size == 0:
            return i
        floor += int(ok[0])
    return -1


def _lines(system: Any) -> tuple[np.ndarray, np.ndarray]:
    """The state indices along the queue for each (h, z): (K, Z, B+1); and along the
    gains, ascending, for each (q, z): (B+1, Z, K)."""
    B, K, Z = system.buffer, system.n_channel, system.n_arrival_states
    q, h, z = np.meshgrid(np.arange(B + 1), np.arange(K), np.arange(Z), indexing="ij")
    index = system.state_index(q, h, z)  # (B+1, K, Z)
    by_queue = index.transpose(1, 2, 0)
    order = np.argsort(np.asarray(system.gains), kind="stable")
    by_gain = index[:, order, :].transpose(0, 2, 1)
    return by_queue, by_gain


def policy_structure(
    system: Any,
    mdp: TabularMDP | None = None,
    policy: np.ndarray | None = None,
    lam: float | None = None,
    tol: float = 1e-9,
    solution: Solution | None = None,
) -> dict[str, Any]:
    """Monotonicity of the optimal policy of ``system`` (a :class:`QueueSystem`).

    Args:
        mdp: the system's MDP (built if None).
        policy: (S,) the policy to report on (the solver's; default: policy iteration's).
        lam: solve at this weight of power instead of the MDP's (P1: its lambda*).
        tol: relative tolerance of "optimal action".
        solution: policy iteration's solution of the same problem, when the caller has it
            (its bias is used instead of solving again).

    Returns:
        A JSON-ready dict: ``monotone_in_queue`` and ``monotone_in_gain``, each with
        ``policy`` (the given policy has it), ``some_optimal_policy`` (a policy optimal in
        every reachable state has it) and ``counterexample`` (None, or the state where no
        optimal choice keeps it: queue length, channel state, arrival state and the optimal
        actions there and just before); ``reachable_states``; ``tolerance``.
    """
    mdp = system.mdp() if mdp is None else mdp
    model = mdp if lam is None else mdp.with_weights(lam)
    sol = (
        solution if solution is not None and solution.bias is not None else policy_iteration(model)
    )
    if sol.bias is None:  # not communicating: no one bias, so no optimal action sets
        sets = np.zeros(mdp.valid.shape, dtype=bool)
    else:
        sets = optimal_action_sets(model, np.asarray(sol.bias), tol)
    reach = reachable_states(mdp)
    chosen = np.asarray(sol.greedy if policy is None else policy, dtype=np.int64)
    by_queue, by_gain = _lines(system)
    parts = system.state_parts(np.arange(mdp.n_states))
    gains = np.asarray(system.gains)
    gain_result = _monotone(by_gain, "gain", chosen, sets, reach, parts)
    if len(set(gains.tolist())) < len(gains):
        gain_result["note"] = "channel states of equal gain are taken in their index order"
    out: dict[str, Any] = {
        "monotone_in_queue": _monotone(by_queue, "queue", chosen, sets, reach, parts),
        "monotone_in_gain": gain_result,
        "reachable_states": int(reach.sum()),
        "tolerance": tol,
    }
    if sol.bias is None:  # what can be said: the policy's own shape, nothing of the rest
        for key in ("monotone_in_queue", "monotone_in_gain"):
            out[key].update(some_optimal_policy=None, counterexample=None)
            out[key]["note"] = (
                "the system is not communicating (no single bias), so the optimal actions "
                "of every state are not known: only this policy is checked"
            )
    return out


def _monotone(
    lines: np.ndarray,
    along: str,
    chosen: np.ndarray,
    sets: np.ndarray,
    reach: np.ndarray,
    parts: tuple[np.ndarray, ...],
) -> dict[str, Any]:
    """Whether ``chosen`` and some optimal policy are nondecreasing along every line of
    states (over the reachable ones), with the first counterexample."""
    q_of, h_of, z_of = parts

    def where(s: int) -> dict[str, Any]:
        return {
            "queue": int(q_of[s]),
            "channel": int(h_of[s]),
            "arrival_state": int(z_of[s]),
            "optimal_actions": np.flatnonzero(sets[s]).tolist(),
        }

    follows, counter = True, None
    for line in lines.reshape(-1, lines.shape[-1]):
        kept = line[reach[line]]
        follows &= bool(np.all(np.diff(chosen[kept]) >= 0))
        stuck = _walk(sets[line], reach[line])
        if stuck >= 0 and counter is None:
            before = [int(s) for s in line[:stuck] if reach[s]]
            counter = {
                "at": where(int(line[stuck])),
                "before": where(before[-1]) if before else None,
                "along": along,
            }
    return {"policy": follows, "some_optimal_policy": counter is None, "counterexample": counter}


def structure_text(structure: dict[str, Any]) -> str:
    """Two lines for the terminal."""
    out = []
    for key, what in (
        ("monotone_in_queue", "in the queue length"),
        ("monotone_in_gain", "in the channel gain"),
    ):
        part = structure[key]
        some = part["some_optimal_policy"]
        text = (
            f"monotone {what}: this policy {'yes' if part['policy'] else 'no'}, some "
            f"optimal policy {'unknown' if some is None else 'yes' if some else 'no'}"
        )
        c = part["counterexample"]
        if c is not None:
            at = c["at"]
            text += (
                f" (stuck at q={at['queue']}, h={at['channel']}, z={at['arrival_state']}:"
                f" optimal actions {at['optimal_actions']}"
            )
            if c["before"] is not None:
                text += f", before it {c['before']['optimal_actions']}"
            text += ")"
        out.append(text)
    return "\n".join(out)
