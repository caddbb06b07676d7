"""Which ``joint_states`` samples a controller answers: the stream it serves.

No ROS in here (the controller node feeds it, tests drive it directly). The rule, in
docs/INTERFACES.md ("The sample stream"), for a valid sample stamped ``s`` (ns) against the
latest sample ``L`` the controller accepted:

- no stream yet: ``s`` starts it (:data:`START`);
- ``s == L``: a repetition (:data:`REPEAT`: lockstep's resent sample gets the same command again);
- ``L < s <= max(L, R) + max_jump``: the stream goes on (:data:`CONTINUE`; on the wall clock a few
  samples may be skipped, so a jump ahead up to ``max_jump`` is normal). ``R``: the stamp the
  source has reached by now as the receiver estimates it (wall clock: the arrival time less the
  fastest delivery seen; none on the sim clock), so that a plant that stalled, and published only
  its newest sample once it caught up, goes on however long it stalled;
- ``s > max(L, R) + max_jump``: not this stream (another run, a typo, a replay): refused (:data:`STRAY`),
  and it captures nothing; only ``confirm`` such samples in a row, each continuing the previous
  one (within ``max_jump``), with no sample of the current stream between them, make it the
  stream (:data:`RESYNC`: the controller lost the stream, e.g. its reader history overflowed);
- ``s < L``: sample 0 again, or more than ``back`` (:data:`STALE_PERIODS` periods) behind: the
  stream started over (:data:`RESTART`: a restarted plant, a looped replay); the controller
  resets. Up to ``back`` behind (not 0): an old or reordered sample, refused (:data:`STALE`).
- until a restarted stream has ``confirm`` samples, the stream it replaced is remembered: if that
  one goes on instead (``L_old < s <= L_old + max_jump``), the restart was a stray sample and the
  old stream resumes (:data:`RESUME`), so one stray sample stamped earlier costs the controller
  its switching memory (reset to the last command, bumpless), never a sample.

So lockstep (every sample in order, 0 resent until the first command), replay into a controller
(a bag's stream from its first sample) and the wall clock (skipped samples) see only START,
CONTINUE and REPEAT; a single stray message never stops the loop.
"""
from __future__ import annotations

START, CONTINUE, REPEAT, STALE, STRAY, RESTART, RESUME, RESYNC = (
    "start", "continue", "repeat", "stale", "stray", "restart", "resume", "resync")
#: what is answered (the sample is the controller's to compute)
ANSWERED = (START, CONTINUE, REPEAT, RESTART, RESUME, RESYNC)
#: the controller's memory starts over before the sample is computed
RESETS = (RESTART, RESUME, RESYNC)
#: a sample this many periods behind the stream (or fewer) is stale, not a restart (sample 0 always is)
STALE_PERIODS = 4
#: default bound of a jump ahead that still continues the stream (s)
MAX_JUMP = 0.01
#: default number of consecutive samples of another stream that make it the stream
CONFIRM = 3


class SampleStream:
    """The stream rule above. ``period_ns``; ``max_jump_ns`` (> 0); ``confirm`` (>= 1).

    :meth:`offer` classifies a sample and updates the state; :attr:`last` is the latest
    accepted stamp (-1: none). Counters in :attr:`n` (``stale_states``, ``stray_states``,
    ``stream_restarts``, ``stream_resumes``, ``stream_resyncs``)."""

    __slots__ = ("period_ns", "max_jump_ns", "confirm", "back_ns", "last", "old", "fresh", "cand",
                 "cand_count", "n")

    def __init__(self, period_ns: int, max_jump_ns: int, confirm: int = CONFIRM, counters=None):
        if period_ns <= 0 or max_jump_ns <= 0 or confirm < 1:
            raise ValueError(f"SampleStream: period_ns = {period_ns!r}, max_jump_ns = {max_jump_ns!r} must be > 0, "
                             f"confirm = {confirm!r} >= 1")
        self.period_ns = int(period_ns)
        self.max_jump_ns = int(max_jump_ns)
        self.confirm = int(confirm)
        self.back_ns = STALE_PERIODS * self.period_ns
        self.last = -1          # latest accepted stamp of the stream
        self.old = -1           # latest stamp of the stream a restart replaced (until established)
        self.fresh = 0          # samples the current stream has had since it (re)started
        self.cand = -1          # latest refused sample far ahead (a stream trying to take over)
        self.cand_count = 0
        self.n = counters if counters is not None else {}
        for k in ("stale_states", "stray_states", "stream_restarts", "stream_resumes", "stream_resyncs"):
            self.n.setdefault(k, 0)

    def offer(self, s: int, reached: int = -1) -> str:
        """Classify the sample stamped ``s`` (ns, >= 0) and take it into the state; ``reached``:
        R above (ns; -1: none)."""
        L = self.last
        if L < 0:
            self._begin(s)
            return START
        if s == L:
            self._live()
            return REPEAT
        old = self.old
        if old > L and old < s <= old + self.max_jump_ns:
            # the stream a restart replaced goes on: that restart was a stray sample
            self.n["stream_resumes"] += 1
            self.last, self.old, self.fresh = s, -1, self.confirm
            self._live()
            return RESUME
        if L < s <= (L if L > reached else reached) + self.max_jump_ns:
            self.last = s
            if self.old >= 0:
                self.fresh += 1
                if self.fresh >= self.confirm or s >= self.old:
                    self.old = -1          # the restarted stream is established (or has caught up)
            self._live()
            return CONTINUE
        if s > L:
            # far ahead: refused unless `confirm` of them in a row continue each other
            c = self.cand
            self.cand_count = self.cand_count + 1 if (c >= 0 and c < s <= c + self.max_jump_ns) else 1
            self.cand = s
            if self.cand_count >= self.confirm:
                self.n["stream_resyncs"] += 1
                self.last, self.old, self.fresh = s, -1, self.confirm
                self._live()
                return RESYNC
            self.n["stray_states"] += 1
            return STRAY
        if s != 0 and L - s <= self.back_ns:
            self.n["stale_states"] += 1
            return STALE
        self.n["stream_restarts"] += 1
        self.old = max(self.old, L)
        self._begin(s)
        return RESTART

    def _begin(self, s: int) -> None:
        self.last = s
        self.fresh = 1
        if self.fresh >= self.confirm:
            self.old = -1
        self._live()

    def _live(self) -> None:
        self.cand = -1
        self.cand_count = 0
