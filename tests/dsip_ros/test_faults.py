"""The --fault grammar and the seeded faulty link (dsip_ros.faults): pure, deterministic with a seed."""

from __future__ import annotations

import pytest

from dsip_ros.faults import (
    GRAMMAR,
    FaultLink,
    FaultSpecError,
    KillFault,
    LinkFault,
    parse_fault,
    parse_faults,
)


@pytest.mark.parametrize(("spec", "expected"), [
    ("plan@executor:drop=0.3", LinkFault(drop=0.3)),
    ("plan@executor:drop=0.1,seed=7", LinkFault(drop=0.1, seed=7)),
    ("plan@executor:delay=100", LinkFault(delay_ms=100.0)),
    ("plan@executor:delay=300~100", LinkFault(delay_ms=300.0, jitter_ms=100.0)),
    ("plan@executor:duplicate=0.2,reorder=0.05", LinkFault(duplicate=0.2, reorder=0.05)),
    (" plan@executor:drop=1 ", LinkFault(drop=1.0)),
    ("kill-planner@100", KillFault("planner", 100.0)),
    ("kill-executor@12.5", KillFault("executor", 12.5)),
    ("kill-executor@60#1", KillFault("executor", 60.0, host_index=1)),
])
def test_good_specs_parse_and_print_back(spec: str, expected) -> None:
    fault = parse_fault(spec)
    assert fault == expected
    assert parse_fault(fault.spec()) == fault


@pytest.mark.parametrize(("spec", "why"), [
    ("", "expected TOPIC@NODE"),
    ("drop=0.3", "expected TOPIC@NODE"),
    ("plan@executor:drop=1.5", "between 0 and 1"),
    ("plan@executor:drop=-0.1", "between 0 and 1"),
    ("plan@executor:drop=nan", "finite"),
    ("plan@executor:drop=abc", "needs a number"),
    ("plan@executor:delay=100ms", "MS or MS~JITTER_MS"),
    ("plan@executor:delay=50~100", "cannot exceed the delay"),
    ("plan@executor:delay=9000", "between 0 and 5000"),
    ("plan@executor:drop=0", "no effect"),
    ("plan@executor:drop", "is not NAME=VALUE"),
    ("plan@executor:drop=0.1,drop=0.2", "given twice"),
    ("plan@executor:teleport=1", "unknown effect 'teleport'"),
    ("plan@executor:seed=x,drop=0.1", "non-negative integer"),
    ("states@executor:drop=0.1", "topic must be one of plan"),
    ("plan@bridge:drop=0.1", "node must be one of executor"),
    ("kill-bridge@10", "target must be one of planner, executor"),
    ("kill-planner@0", "positive"),
    ("kill-planner@soon", "needs a number"),
    ("kill-planner@10#1", "not valid for kill-planner"),
])
def test_bad_specs_are_refused_with_the_grammar(spec: str, why: str) -> None:
    with pytest.raises(FaultSpecError) as info:
        parse_fault(spec)
    assert why in str(info.value)
    assert GRAMMAR in str(info.value)       # the message teaches the grammar
    assert isinstance(info.value, ValueError)


def test_a_run_gives_link_faults_seeds_and_refuses_a_boundary_named_twice() -> None:
    faults = parse_faults(["plan@executor:drop=0.3", "kill-planner@10"], run_seed=2)
    assert faults == (LinkFault(drop=0.3, seed=2000), KillFault("planner", 10.0))
    assert parse_faults(["plan@executor:drop=0.3,seed=5"], run_seed=2)[0].seed == 5
    with pytest.raises(FaultSpecError, match="already has a fault"):
        parse_faults(["plan@executor:drop=0.3", "plan@executor:delay=100"], run_seed=0)
    with pytest.raises(FaultSpecError, match="already has a fault"):
        parse_faults(["kill-executor@10", "kill-executor@20#0"], run_seed=0)


def _run(link: FaultLink, n: int, period_s: float = 0.4) -> list[tuple[float, int]]:
    """Offer messages 0..n-1 one period apart; (delivery time, message) of everything delivered."""
    got = []
    t = 0.0
    for i in range(n):
        link.offer(i, now_s=t, key=i)
        # deliveries are looked at every 0.1 s step until the next message
        for k in range(4):
            now = t + 0.1 * k
            got += [(round(now, 6), m) for m in link.due(now)]
        t += period_s
    for k in range(60):
        got += [(round(t + 0.1 * k, 6), m) for m in link.due(t + 0.1 * k)]
    return got


def test_drop_loses_about_its_share_and_the_same_seed_loses_the_same_messages() -> None:
    fault = LinkFault(drop=0.3, seed=11)
    a, b = FaultLink(fault), FaultLink(fault)
    got_a, got_b = _run(a, 1000), _run(b, 1000)
    assert got_a == got_b                                   # deterministic with the seed
    assert a.dropped == 1000 - len(got_a) and 250 <= a.dropped <= 350
    assert [m for _, m in got_a] == sorted(m for _, m in got_a)   # no reordering from dropping alone
    other = _run(FaultLink(LinkFault(drop=0.3, seed=12)), 1000)
    assert [m for _, m in other] != [m for _, m in got_a]   # another seed, other losses


def test_decisions_depend_on_the_message_key_not_on_what_came_before() -> None:
    """Every executor host decides the same about the same plan, even one that missed earlier plans."""
    fault = LinkFault(drop=0.5, seed=3)
    full, late = FaultLink(fault), FaultLink(fault)
    for i in range(100):
        full.offer(i, 0.0, key=i)
    for i in range(50, 100):
        late.offer(i, 0.0, key=i)
    assert [m for m in full.due(0.0) if m >= 50] == late.due(0.0)


def test_a_fixed_delay_holds_every_message_that_long() -> None:
    link = FaultLink(LinkFault(delay_ms=300.0))
    got = _run(link, 10)
    assert [m for _, m in got] == list(range(10))
    assert all(at == pytest.approx(0.4 * m + 0.3) for at, m in got)
    assert link.delayed == 10 and link.in_flight == 0


def test_jitter_spreads_the_delay_within_its_bounds() -> None:
    link = FaultLink(LinkFault(delay_ms=300.0, jitter_ms=100.0, seed=1))
    delays = []
    for i in range(200):
        link.offer(i, now_s=10.0 * i, key=i)
        for k in range(1, 60):
            if link.due(10.0 * i + 0.01 * k):
                delays.append(0.01 * k)
                break
    assert len(delays) == 200
    assert min(delays) >= 0.2 - 1e-9 and max(delays) <= 0.4 + 0.01
    assert max(delays) - min(delays) > 0.1


def test_duplicate_delivers_a_message_twice() -> None:
    link = FaultLink(LinkFault(duplicate=1.0))
    link.offer("a", 0.0, key=1)
    assert link.due(0.0) == ["a", "a"] and link.duplicated == 1


def test_reorder_lets_the_next_message_overtake() -> None:
    link = FaultLink(LinkFault(reorder=1.0, seed=0))
    link.offer("first", 0.0, key=1)
    assert link.due(1.0) == []                    # held back until another message passes
    assert link.in_flight == 1
    # a message that is not itself held (reorder decided per key: find one the RNG lets pass)
    mixed = FaultLink(LinkFault(reorder=0.5, seed=4))
    order = []
    for i in range(40):
        mixed.offer(i, float(i), key=i)
        order += mixed.due(float(i))
    assert sorted(order) == list(range(len(order))) and mixed.reordered > 0
    held_then_passed = [i for i in range(len(order) - 1) if order[i] > order[i + 1]]
    assert held_then_passed                       # some message arrived after a later one
    assert mixed.counts()["reordered"] == mixed.reordered


def test_link_fault_config_validates_with_a_reason() -> None:
    with pytest.raises(ValueError, match="share between 0 and 1"):
        LinkFault(duplicate=2.0)
    with pytest.raises(ValueError, match="no effect"):
        LinkFault()
    with pytest.raises(ValueError, match="positive"):
        KillFault("planner", -1.0)
