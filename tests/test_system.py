"""QueueSystem validation and the TabularMDP it builds."""

from __future__ import annotations

import numpy as np
import pytest

from qgreedyucb import QueueSystem
from qgreedyucb.errors import QGreedyUCBError


def test_valid_actions_follow_eq2(paper_b12: QueueSystem) -> None:
    mdp = paper_b12.mdp()
    B, M, C = 12, 5, 5
    for q in range(B + 1):
        expected = [c for c in range(C + 1) if 0 <= q - c <= B - M]
        assert mdp.valid_actions(q).tolist() == expected


def test_transition_rows_sum_to_one_and_stay_in_buffer() -> None:
    for overflow in ("drop", "reject"):
        mdp = QueueSystem(10, 5, 4, 0.4, overflow=overflow).mdp()
        p = mdp.next_prob.sum(axis=2)
        assert np.allclose(p[mdp.valid], 1.0)
        assert mdp.next_state.min() >= 0 and mdp.next_state.max() <= 10
        assert mdp.valid.any(axis=1).all()


def test_transition_law_eq4(paper_b6: QueueSystem) -> None:
    mdp = paper_b6.mdp()
    q, c = 4, 2
    assert mdp.next_state[q, c].tolist() == [2, 5]
    assert np.allclose(mdp.next_prob[q, c], [0.6, 0.4])
    assert mdp.reward[q, c] == pytest.approx(-(4 / (0.4 * 3) + 4))


def test_overflow_rules_at_full_buffer() -> None:
    drop = QueueSystem(10, 5, 4, 0.4, overflow="drop", drop_penalty=2.0).mdp()
    assert drop.valid_actions(10).tolist() == [4]
    assert drop.next_state[10, 4].tolist() == [6, 10]
    assert drop.drops[10, 4].tolist() == [0.0, 1.0]
    assert drop.reward[10, 4] == pytest.approx(-(10 / 2 + 16 + 0.4 * 2.0))
    reject = QueueSystem(10, 5, 4, 0.4, overflow="reject").mdp()
    assert reject.next_state[10, 4].tolist() == [6, 6]
    assert reject.drops[10, 4].tolist() == [0.0, 5.0]


def test_power_function_and_table() -> None:
    sys_f = QueueSystem(6, 3, 3, 0.4, power=lambda c: 2**c - 1)
    assert sys_f.power_costs == (0.0, 1.0, 3.0, 7.0)
    sys_t = QueueSystem(6, 3, 3, 0.4, power=[0, 1, 3, 7])
    assert sys_t == sys_f


BAD = [
    (dict(buffer=0), "buffer=0"),
    (dict(buffer=6.5), "buffer=6.5"),
    (dict(batch=0), "batch=0"),
    (dict(max_tx=-1), "max_tx=-1"),
    (dict(buffer=3, batch=3), "batch=3: must be smaller than buffer=3"),
    (dict(alpha=0.0), "alpha=0.0: must lie in (0, 1]"),
    (dict(alpha=1.5), "alpha=1.5"),
    (dict(alpha=float("nan")), "alpha=nan: must be finite"),
    (dict(lam=-1.0), "lam=-1.0: must be >= 0"),
    (dict(lam=float("inf")), "lam=inf: must be finite"),
    (dict(overflow="spill"), "overflow='spill': unknown rule; allowed: 'error', 'drop', 'reject'"),
    (dict(power=[0, 1, 0.5, 9]), "must be strictly increasing"),
    (dict(power=[0, 3, 4, 5]), "must be convex"),
    (dict(power=[0, 1]), "needs max_tx + 1 = 4 costs"),
    (dict(drop_penalty=-1), "drop_penalty=-1"),
    (dict(buffer=10, batch=5, max_tx=4), "overflow='drop'"),
]


@pytest.mark.parametrize(("change", "text"), BAD)
def test_bad_parameters_name_parameter_and_rule(change: dict[str, object], text: str) -> None:
    params: dict[str, object] = dict(buffer=6, batch=3, max_tx=3, alpha=0.4)
    params.update(change)
    with pytest.raises(ValueError) as info:
        QueueSystem(**params)  # type: ignore[arg-type]
    assert text in str(info.value)
    assert "\n" not in str(info.value)


def test_a_system_too_large_for_memory_is_refused_before_allocating() -> None:
    """The estimate is refused at once (it was a MemoryError traceback after 12 s at
    B = 1e8) and bounds what the MDP really takes."""
    import time

    from qgreedyucb.errors import QGreedyUCBError

    start = time.perf_counter()
    with pytest.raises(
        QGreedyUCBError,
        match=r"buffer=1000000000: this system has "
        r"1,000,000,001 states x 6 actions, and its MDP needs about 894 GiB",
    ):
        QueueSystem(10**9, 5, 5, 0.4).mdp()
    assert time.perf_counter() - start < 5.0, "refused before any work"
    system = QueueSystem(2000, 5, 20, 0.4, channel_gains="1,0.5", channel_matrix="0.9,0.1;0.2,0.8")
    mdp = system.mdp()
    held = sum(
        getattr(mdp, n).nbytes
        for n in ("valid", "next_state", "next_prob", "next_reward", "delay", "power", "drops")
    )
    assert held <= system.mdp_bytes() <= 4 * held
    with pytest.raises(
        QGreedyUCBError, match=r"needs about 0\.0213 GiB; allowed: at most 0\.000977 GiB$"
    ):
        system.check_fits(limit=2**20)


def test_every_action_is_allowed_for_a_user_of_the_multi_user_system() -> None:
    system = QueueSystem(buffer=6, batch=3, max_tx=3, alpha=0.4, drop_penalty=2.0)
    paper, every = system.mdp(), system.mdp(actions="all")
    q = np.arange(7)
    assert (every.valid == (np.arange(4)[None, :] <= np.minimum(q, 3)[:, None])).all()
    assert (paper.valid <= every.valid).all()  # Eq. (2)'s actions are among them
    assert paper.drops.max() == 0  # Eq. (2) never loses a packet
    # sending nothing from a full buffer loses the whole batch of 3, with probability alpha
    lost = (every.next_prob[6, 0] * every.drops[6, 0]).sum()
    assert lost == pytest.approx(0.4 * 3)
    on_paper = paper.valid
    assert np.array_equal(every.next_prob[on_paper], paper.next_prob[on_paper])
    with pytest.raises(QGreedyUCBError, match="actions='some': allowed: 'paper', 'all'"):
        system.mdp(actions="some")
