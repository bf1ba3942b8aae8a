"""The validator's sequence window (``comms.validate.SequenceWindow``, check 6): poisoning by a jump is
refused without losing the genuine sender, restarts are followed, replays stay refused."""

from __future__ import annotations

import random

from hypothesis import given, settings
from hypothesis import strategies as st

from encircle.comms import LinkStatus, Mode, StateMessage, StatusMessage, encode, state_topic, status_topic
from encircle.comms.messages import MAX_SEQ
from encircle.comms.transport import NeighbourTable
from encircle.comms.validate import MessageValidator, Reason, SequenceWindow

SWARM = "s1"
T = 0.05
NOW = 1.8e9


def genuine(k: int, t0: float = NOW) -> tuple[int, float]:
    return k, t0 + k * T


def test_poisoned_sequence_is_refused_and_the_sender_keeps_talking():
    w = SequenceWindow(100.0)
    for k in range(50):
        seq, ts = genuine(k)
        assert w.check(seq, ts, ts + 0.002) is None
    now = NOW + 49 * T + 0.01
    assert w.check(0xFFFFFFF5, now + 0.2, now) == Reason.SEQ_JUMP  # valid time, even 0.2 s ahead
    for k in range(50, 100):
        seq, ts = genuine(k)
        assert w.check(seq, ts, ts + 0.002) is None, k  # not one genuine message lost


def test_jump_allowance_follows_the_elapsed_time():
    """A 3 s silence (broker outage) allows the 60-period jump; the same jump 50 ms later does not."""
    w = SequenceWindow(100.0)
    assert w.check(10, NOW, NOW) is None
    assert w.check(400, NOW + T, NOW + T) == Reason.SEQ_JUMP
    assert w.check(70, NOW + 3.0, NOW + 3.0) is None
    # the sender's clock cannot buy allowance: 10 s ahead in its timestamp, 50 ms on the receiver's clock
    assert w.check(70 + 900, NOW + 13.0, NOW + 3.05) == Reason.SEQ_JUMP


def test_moderate_jump_does_not_hide_the_genuine_messages():
    """An insider's jump small enough to be accepted: the genuine numbers are then inside the window and
    unseen, so they are still accepted (nobody vanishes)."""
    w = SequenceWindow(100.0)
    for k in range(20):
        assert w.check(*genuine(k), NOW + k * T) is None
    now = NOW + 19 * T + 0.01
    assert w.check(19 + 12, now + 0.24, now) is None  # within burst + rate * elapsed
    for k in range(20, 40):
        seq, ts = genuine(k)
        if seq == 31:
            assert w.check(seq, ts, ts) == Reason.REPLAY  # the number the insider used
            continue
        assert w.check(seq, ts, ts) is None, k


def test_replays_and_duplicates_refused():
    w = SequenceWindow(100.0)
    for k in range(300):
        assert w.check(*genuine(k), NOW + k * T) is None
    now = NOW + 300 * T
    assert w.check(*genuine(299), now) == Reason.REPLAY  # duplicate of the newest
    assert w.check(*genuine(200), now) == Reason.REPLAY  # duplicate inside the window
    assert w.check(*genuine(3), now) == Reason.REPLAY  # below the window, older timestamp
    assert w.resets == 0 and w.resyncs == 0


def test_restart_from_zero_is_followed_at_once():
    w = SequenceWindow(100.0)
    for k in range(100):
        assert w.check(*genuine(k), NOW + k * T) is None
    t1 = NOW + 100 * T + 2.0  # rebooted 2 s later, counts from 0 again
    for k in range(10):
        assert w.check(*genuine(k, t1), t1 + k * T) is None, k
    assert w.resets == 1


def test_quick_counter_reset_and_counter_starting_anywhere_resync():
    """A counter reset within 0.5 s, or a restart that counts from an arbitrary number: refused until
    ``resync_after`` (3) consistent messages, then followed."""
    for start in (0, 3_000_000_000):
        w = SequenceWindow(100.0)
        for k in range(100, 400):
            assert w.check(*genuine(k), NOW + k * T) is None
        t1 = NOW + 400 * T
        got = [w.check(start + k, t1 + k * T, t1 + k * T) for k in range(6)]
        assert got[:2] != [None, None] and got[2:] == [None] * 4, (start, got)
        assert w.resyncs + w.resets == 1


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    loss=st.floats(0.0, 0.5),
    jitter=st.floats(0.0, 0.2),
    poison_seq=st.integers(0, MAX_SEQ),
    poison_lead=st.floats(-0.9, 0.25),
    at=st.integers(5, 150),
)
def test_genuine_stream_with_loss_jitter_and_one_poisoned_message(seed, loss, jitter, poison_seq, poison_lead, at):
    """Whatever one injected message carries (any sequence number, a timestamp the freshness checks let
    through), every genuine message of a sender with loss and reordering jitter is accepted once."""
    rng = random.Random(seed)
    arrivals = []
    for k in range(200):
        if rng.random() < loss:
            continue
        seq, ts = genuine(k)
        arrivals.append((ts + rng.uniform(0.0, jitter), seq, ts, True))
    t_poison = NOW + at * T
    arrivals.append((t_poison, poison_seq, t_poison + poison_lead, False))
    arrivals.sort()
    w = SequenceWindow(100.0)
    for now, seq, ts, real in arrivals:
        r = w.check(seq, ts, now)
        if real:
            assert r is None or (r == Reason.REPLAY and seq == poison_seq), (seq, r)


def test_validator_counts_the_jump_and_ignores_wills():
    t = [NOW]
    v = MessageValidator(SWARM, clock=lambda: t[0])
    top = state_topic(SWARM, 1)

    def state(seq):
        return encode(StateMessage(1, seq, t[0], 39.0, 117.0, 10.0, 1.0, 0.0, 0.0, Mode.TRACKING))

    for k in range(5):
        t[0] = NOW + k * T
        assert v.validate(top, state(k)).ok
    r = v.validate(top, state(0xFFFFFFF5))
    assert r.reason == Reason.SEQ_JUMP and v.rejections[Reason.SEQ_JUMP] == 1 and "jumps" in r.detail
    t[0] += T
    assert v.validate(top, state(5)).ok
    # a last will (OFFLINE, MAX_SEQ) is accepted every time the broker publishes it, and leaves the window
    will = encode(StatusMessage(1, MAX_SEQ, NOW, LinkStatus.OFFLINE, Mode.EMERGENCY))
    st_top = status_topic(SWARM, 1)
    assert v.validate(st_top, encode(StatusMessage(1, 7, t[0], LinkStatus.ONLINE, Mode.TRACKING))).ok
    assert v.validate(st_top, will).ok and v.validate(st_top, will).ok
    t[0] += 1.0
    assert v.validate(st_top, encode(StatusMessage(1, 8, t[0], LinkStatus.ONLINE, Mode.TRACKING))).ok


def test_neighbour_table_orders_by_time_so_a_restart_is_newer_at_once():
    tab = NeighbourTable([1], max_age_s=0.25)
    assert tab.update(1, 500, NOW, [0, 0, 0], [0, 0, 0])
    assert not tab.update(1, 499, NOW - T, [1, 0, 0], [0, 0, 0])  # late, older
    assert tab.update(1, 0, NOW + T, [2, 0, 0], [0, 0, 0])  # restarted sender: newer by its time
    assert tab.view(NOW + T).fresh.all() and tab.view(NOW + T).pos[0, 0] == 2.0
