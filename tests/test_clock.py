"""The lockstep clock (hil_bridge/clock.py): the bridge simulates while its client computes, and no answer
or command ever takes effect at a time that depends on when the bridge happened to read it."""

from __future__ import annotations

import math
from collections import deque

from hypothesis import given, settings
from hypothesis import strategies as st

from hil_bridge.clock import SimClock

DT = 1.0 / 240.0
PERIOD_STEPS = 5                    # LOCAL_POSITION_NED at 50 Hz on a 240 Hz step: every 4.8 steps
LEAD = PERIOD_STEPS * DT + 1e-9     # as the bridge sets it (bridge._unit)


def _stamp(t_s: float) -> float:
    return math.floor(t_s * 1000.0) / 1000.0     # time_boot_ms, as the client reads it


def _answered_clock(overlap: bool = True) -> SimClock:
    c = SimClock(DT, lockstep=True, lead_s=LEAD, overlap=overlap)
    c.published(0.0)
    c.grant_stamped(0.0)
    return c


def test_the_bridge_runs_on_after_a_state_until_its_answer_is_due() -> None:
    c = _answered_clock()
    ran: list[float] = []
    state_t = None
    while c.may_step():
        if len(ran) == 7:
            state_t = c.t_s
            c.published(c.t_s)            # a state goes out mid-run: the bridge keeps stepping
        ran.append(c.t_s)
        c.advance()
    assert state_t is not None
    due = c.apply_time(_stamp(state_t))
    assert ran[-1] < due - 1e-9 <= c.t_s            # it stopped at the first step the answer is due by
    assert len([t for t in ran if t > state_t]) >= PERIOD_STEPS - 1    # and simulated on while it was out
    assert c.grant_stamped(_stamp(state_t)) == due
    assert c.may_step()


def test_an_answer_stands_for_the_states_before_it() -> None:
    c = _answered_clock()
    for _ in range(3 * PERIOD_STEPS):
        if round(c.t_s / DT) % PERIOD_STEPS == 0:
            c.published(c.t_s)
        c.advance()
    assert len(c.unanswered) >= 2
    c.grant_stamped(_stamp(c.t_s - DT))
    assert not c.unanswered


def test_before_any_stamped_answer_unstamped_messages_pace_the_run() -> None:
    c = SimClock(DT, lockstep=True, lead_s=LEAD)
    while c.may_step():
        c.advance()
    assert c.t_s > LEAD - 1e-9
    c.grant()
    assert c.may_step()
    for _ in range(1000):                 # a client that never stamps: memory stays bounded
        c.published(c.t_s)
        c.advance()
    assert len(c.unanswered) <= round(1.1 / DT)


@settings(max_examples=60, deadline=None)
@given(delays=st.lists(st.integers(0, 12), min_size=40, max_size=40),
       read_every=st.integers(1, 7), commands=st.sets(st.integers(1, 38), max_size=8),
       late=st.sets(st.integers(1, 38), max_size=8), overlap=st.booleans())
def test_when_anything_takes_effect_does_not_depend_on_when_it_was_read(delays, read_every, commands,
                                                                        late, overlap) -> None:
    """A client answers the k-th state delays[k] bridge iterations after it went out, sending command k (if
    any) just before that answer, and a late command k just after it (a stale tick's, say); the bridge reads
    its socket every read_every iterations and whenever it is blocked. Every answer and command takes
    effect at a time fixed by the states alone (a late one with the next answer), never after the bridge
    has passed it."""
    c = _answered_clock(overlap)
    outbox: deque[tuple[int, str, float]] = deque()     # (iteration it arrives, kind, stamp)
    states: list[float] = []
    effects: list[tuple[str, float]] = []
    it = 0
    last_run = -1.0
    while len(states) < 40 or outbox:
        it += 1
        blocked = not c.may_step()
        if blocked or it % read_every == 0:
            while outbox and outbox[0][0] <= it:
                _, kind, stamp = outbox.popleft()
                next_state = math.ceil(round(c.t_s / DT) / PERIOD_STEPS) * PERIOD_STEPS * DT
                at = c.command_at(next_state) if kind != "answer" else c.grant_stamped(stamp)
                # never late: the step it is due by (apply_due: at <= t + 1e-9) has not run yet
                assert at is not None and not at <= last_run + 1e-9
                effects.append((kind, at))
        if not c.may_step():
            assert outbox or len(states) >= 40, "deadlock"
            continue
        if len(states) < 40 and round(c.t_s / DT) % PERIOD_STEPS == 0:
            k = len(states)
            states.append(c.t_s)
            c.published(c.t_s)
            arrive = max(it + delays[k], outbox[-1][0] if outbox else 0)    # the client answers in order
            if k in commands:
                outbox.append((arrive, "command", 0.0))
            outbox.append((arrive, "answer", _stamp(c.t_s)))
            if k in late:
                outbox.append((arrive, "late", 0.0))
        last_run = c.t_s
        c.advance()
    want = []
    dues = [c.apply_time(_stamp(t)) for t in states]
    for k, due in enumerate(dues):
        want += [("command", due)] * (k in commands) + [("answer", due)]
        if k in late:
            want.append(("late", dues[k + 1]))
    assert effects == want


def test_without_overlap_the_bridge_never_runs_past_the_newest_answer() -> None:
    """A client that also reads the bridge on the wall clock (the range image on Zenoh) keeps the old pacing: the
    step after a published state waits for its answer, so the image cannot fall behind the state."""
    c = SimClock(DT, lockstep=True, lead_s=LEAD, overlap=False)
    c.published(0.0)
    c.grant_stamped(0.0)
    ran = 0
    while c.may_step():
        if ran == 2:
            c.published(c.t_s)
        ran += 1
        c.advance()
    assert c.t_s <= c.apply_time(0.0) + DT            # stopped at the answer to the first state
    overlapped = _answered_clock()
    for _ in range(ran):
        overlapped.advance()
    assert overlapped.may_step()                       # the overlapping clock would have gone on


def test_without_overlap_the_first_answers_grant_does_not_run_past_the_next_answer_due() -> None:
    """The service's first tick sends a command, then its first stamped setpoint, in one datagram: the command,
    read before any stamp, grants a lead from the bridge's current step, which reaches past the answer to the
    second state. Without overlap the bridge ran on to it anyway (to 0.050 s instead of stopping at 0.0417 s),
    so the second tick's commands (the arm) took effect at 0.0417 s or at 0.050 s, as the bridge read them."""
    c = SimClock(DT, lockstep=True, lead_s=LEAD, overlap=False)
    states = []
    while c.may_step():                   # before the client: the first lead
        if round(c.t_s / DT) % PERIOD_STEPS == 0:
            states.append(c.t_s)
            c.published(c.t_s)
        c.advance()
    assert len(states) == 2
    c.grant()                             # the first tick's command...
    c.grant_stamped(_stamp(states[0]))    # ...and its answer to the first state
    assert c.granted_s > c.apply_time(_stamp(states[1]))
    last_run = -1.0
    while c.may_step():
        if round(c.t_s / DT) % PERIOD_STEPS == 0:
            c.published(c.t_s)
        last_run = c.t_s
        c.advance()
    due = c.apply_time(_stamp(states[1]))
    assert last_run < due - 1e-9 <= c.t_s        # stopped at the step the second answer is due by
    assert c.command_at(c.t_s) == due            # the second tick's command: with that answer, never late
