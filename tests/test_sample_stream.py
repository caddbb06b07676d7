"""The sample-stream rule of the controllers (backlash_common.sample_stream), without ROS: what
lockstep, replay and the wall clock produce is always answered; a single stray sample never
stops the stream; restarts are seen; properties over arbitrary stamp sequences."""
from __future__ import annotations

from hypothesis import given, settings, strategies as st

from backlash_common import sample_stream as SS

PNS = 250_000
JUMP = 40 * PNS


def _stream(confirm=3):
    return SS.SampleStream(PNS, JUMP, confirm)


def _offer(g, ks):
    return [g.offer(k * PNS) for k in ks]


def test_lockstep_replay_and_wall_streams_are_answered():
    g = _stream()
    # lockstep: sample 0 resent until the first command, then every sample once, in order
    assert _offer(g, [0, 0, 0, 1, 2, 3]) == [SS.START, SS.REPEAT, SS.REPEAT, SS.CONTINUE, SS.CONTINUE, SS.CONTINUE]
    # wall clock: skipped samples (up to max_jump) continue it
    assert _offer(g, [5, 9, 49]) == [SS.CONTINUE] * 3
    assert g.n["stray_states"] == g.n["stale_states"] == g.n["stream_restarts"] == 0


def test_stray_ahead_is_refused_and_captures_nothing():
    g = _stream()
    _offer(g, range(10))
    assert g.offer(1600 * PNS) == SS.STRAY           # another run's sample, 0.4 s later
    assert _offer(g, [10, 11]) == [SS.CONTINUE, SS.CONTINUE]
    assert g.last == 11 * PNS and g.n["stray_states"] == 1
    # strays interleaved with the live stream never take over
    for k in range(12, 40):
        assert g.offer((k + 5000) * PNS) == SS.STRAY
        assert g.offer(k * PNS) == SS.CONTINUE


def test_another_stream_takes_over_after_confirm_samples_in_a_row():
    g = _stream(confirm=3)
    _offer(g, range(5))
    assert _offer(g, [9000, 9001, 9002, 9003]) == [SS.STRAY, SS.STRAY, SS.RESYNC, SS.CONTINUE]
    assert g.n["stream_resyncs"] == 1 and g.n["stray_states"] == 2


def test_a_plant_that_stalled_goes_on():
    """Wall clock: a plant held up for longer than max_jump publishes only its newest sample once
    it caught up. With the stamp the plant has reached (R, from the fastest delivery seen) that
    sample continues the stream; without it, or ahead of R by more than max_jump, it is a stray."""
    g = _stream()
    _offer(g, range(10))
    stalled = 10 + 55                                 # 55 periods held up (max_jump: 40)
    assert g.offer(stalled * PNS, reached=stalled * PNS - 3_000) == SS.CONTINUE
    assert g.offer((stalled + 1) * PNS, reached=(stalled + 1) * PNS) == SS.CONTINUE
    assert g.offer((stalled + 1 + 41) * PNS, reached=(stalled + 1) * PNS) == SS.STRAY   # beyond R + max_jump
    assert g.offer(9000 * PNS, reached=(stalled + 2) * PNS) == SS.STRAY                 # another run
    assert g.n["stray_states"] == 2 and g.n["stream_resyncs"] == 0
    g = _stream()
    _offer(g, range(10))
    assert g.offer(65 * PNS) == SS.STRAY                                     # R unknown (the sim clock)
    assert g.offer(66 * PNS, reached=-1) == SS.STRAY
    # R behind the stream (a plant whose deliveries got faster) never narrows max_jump
    g = _stream()
    _offer(g, range(10))
    assert g.offer(49 * PNS, reached=0) == SS.CONTINUE


def test_restart_at_zero_and_jump_back():
    g = _stream()
    _offer(g, range(100))
    assert _offer(g, [0, 0, 1, 2, 3, 4]) == [SS.RESTART, SS.REPEAT] + [SS.CONTINUE] * 4   # a restarted plant
    assert g.n["stream_restarts"] == 1
    _offer(g, range(5, 60))
    assert g.offer(10 * PNS) == SS.RESTART            # a jump back by more than STALE_PERIODS
    g = _stream()
    _offer(g, range(20))
    assert _offer(g, [18, 16, 15]) == [SS.STALE] * 3   # a few samples behind: stale, not a restart
    assert g.offer(1 * PNS) == SS.RESTART
    g = _stream()
    _offer(g, [0, 1])
    assert g.offer(0) == SS.RESTART                   # sample 0 again is always a restart


def test_a_stray_sample_stamped_earlier_costs_no_sample():
    g = _stream()
    _offer(g, range(500))
    assert g.offer(0) == SS.RESTART                   # e.g. a stray sample 0 of another plant
    assert g.offer(500 * PNS) == SS.RESUME            # the live stream goes on: it resumes at once
    assert _offer(g, [501, 502]) == [SS.CONTINUE] * 2
    assert g.n["stream_resumes"] == 1
    # once the restarted stream has confirm samples, the old one is forgotten
    g = _stream(confirm=3)
    _offer(g, range(500))
    assert _offer(g, [0, 1, 2]) == [SS.RESTART, SS.CONTINUE, SS.CONTINUE]
    assert g.old == -1 and g.offer(500 * PNS) == SS.STRAY


samples = st.lists(st.integers(min_value=0, max_value=20_000), max_size=200)


@settings(max_examples=200, deadline=None)
@given(pre=samples, stray=st.integers(min_value=0, max_value=20_000), n_live=st.integers(1, 30))
def test_one_stray_never_stops_a_live_stream(pre, stray, n_live):
    """Whatever came before, a live stream in order, with one arbitrary sample inserted, is
    answered at every live sample once it is under way (never more than confirm samples lost)."""
    g = _stream()
    for k in pre:
        g.offer(k * PNS)
    start = 30_000
    live = list(range(start, start + 4 + n_live))
    for k in live[:4]:                  # the live stream under way (confirmed)
        g.offer(k * PNS)
    g.offer(stray * PNS)
    answered = [g.offer(k * PNS) in SS.ANSWERED for k in live[4:]]
    assert all(answered)


@settings(max_examples=200, deadline=None)
@given(seq=st.lists(st.tuples(st.integers(0, 3), st.integers(0, 2_000)), max_size=300))
def test_arbitrary_sequences_keep_the_state_consistent(seq):
    g = _stream()
    for kind, v in seq:
        s = v * PNS if kind else v            # on the grid or not
        r = g.offer(s)
        assert r in (SS.START, SS.CONTINUE, SS.REPEAT, SS.STALE, SS.STRAY, SS.RESTART, SS.RESUME, SS.RESYNC)
        if r in SS.ANSWERED:
            assert g.last == s
        assert g.last >= 0
        assert g.old == -1 or g.old > g.last       # a replaced stream is only ever ahead
