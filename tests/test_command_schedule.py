"""The computational-delay contract of the plant (backlash_plant.command_schedule), without ROS or
a clock: the command of sample k acts over [t_{k+N}, t_{k+N+1}); a missed deadline holds the last
command (or applies a newer late one); zero torque only once the held command has outlived its
interval by more than command_timeout."""
import pytest

from backlash_plant.command_schedule import ACCEPTED, FUTURE, LATE, STALE, CommandSchedule

PNS = 250_000


def test_delay_zero_needs_the_command_of_the_sample():
    s = CommandSchedule(0, PNS, 2 * PNS, u_init=0.5)
    assert not s.ready(0)
    assert s.offer(0, 1.0, current_ns=0) == ACCEPTED
    assert s.ready(0) and s.torque(0) == (1.0, "command")
    assert s.offer(0, 9.0, current_ns=PNS) == STALE          # already applied
    assert s.offer(2 * PNS, 9.0, current_ns=PNS) == FUTURE   # not yet published
    assert s.n["deadline_misses"] == 0 and s.n["on_time_steps"] == 1


def test_delay_two_schedule_with_a_miss_and_a_late_command():
    s = CommandSchedule(2, PNS, 10 * PNS, u_init=0.5)
    assert s.ready(0) and s.ready(1) and not s.ready(2)
    assert s.torque(0) == (0.5, "initial") and s.torque(1) == (0.5, "initial")
    s.offer(0, 1.0, current_ns=PNS)
    s.offer(PNS, 2.0, current_ns=PNS)
    assert s.ready(2) and s.torque(2) == (1.0, "command")     # u_0 over [t_2, t_3)
    assert s.torque(3) == (2.0, "command")
    # the command of sample 2 misses tick 4: the last one is held
    assert not s.ready(4)
    assert s.torque(4) == (2.0, "held")
    # ... and arrives late; the command of sample 3 is missing too at tick 5: the late one, newer
    # than the held one, is applied
    assert s.offer(2 * PNS, 3.0, current_ns=5 * PNS) == LATE
    assert s.torque(5) == (3.0, "late")
    s.offer(4 * PNS, 5.0, current_ns=5 * PNS)
    assert s.offer(3 * PNS, 4.0, current_ns=5 * PNS) == LATE   # its tick (5) has passed
    assert s.torque(6) == (5.0, "command")                     # u_4 over [t_6, t_7); u_3 dropped
    assert s.n["dropped_commands"] == 1
    assert s.offer(3 * PNS, 4.0, current_ns=6 * PNS) == STALE  # older than the one applied
    assert (s.n["deadlines"], s.n["deadline_misses"]) == (5, 2)
    assert (s.n["held_steps"], s.n["late_steps"], s.n["zero_torque_steps"]) == (1, 1, 0)
    assert s.n["late_commands"] == 2


def test_zero_torque_only_after_command_timeout():
    from backlash_plant.plant_node import COMMAND_TIMEOUT, PARAMS
    assert {p.name: p for p in PARAMS}["command_timeout"].default == COMMAND_TIMEOUT == 0.1
    timeout_ns = int(round(COMMAND_TIMEOUT * 1e9))
    s = CommandSchedule(2, PNS, timeout_ns, u_init=0.0)
    s.torque(0)
    s.torque(1)
    s.offer(0, 3.0, current_ns=0)
    assert s.torque(2) == (3.0, "command")
    # the controller stops: held while the command has outlived its interval by <= 100 ms (400
    # periods), zero torque from then on; never NaN, never anything else
    kinds = [s.torque(k) for k in range(3, 3 + 400 + 5)]
    assert kinds[:400] == [(3.0, "held")] * 400
    assert kinds[400:] == [(0.0, "zero")] * 5
    # commands again: applied on time, held (not zero) when the next one is late
    assert s.offer(406 * PNS, -1.0, current_ns=407 * PNS) == ACCEPTED
    assert s.torque(408) == (-1.0, "command")
    assert s.torque(409) == (-1.0, "held")


def test_the_initial_torque_is_the_command_of_sample_minus_one():
    s = CommandSchedule(1, PNS, 2 * PNS, u_init=0.7)
    assert s.torque(0) == (0.7, "initial")
    # no command ever: held for command_timeout (2 periods) beyond its interval [t_0, t_1), then zero
    assert [s.torque(k) for k in (1, 2, 3, 4)] == [(0.7, "held"), (0.7, "held"), (0.0, "zero"), (0.0, "zero")]
    assert not s.got_command


def test_missing_commands_after_the_last_step():
    s = CommandSchedule(2, PNS, PNS, 0.0)
    for k in range(2):
        s.torque(k)
    s.offer(0, 1.0, 2 * PNS)
    s.torque(2)
    s.offer(2 * PNS, 1.0, 2 * PNS)
    # steps = 4: commands 0..3 are computed; 1 and 3 are still to come
    assert s.missing(4) == [PNS, 3 * PNS]


def test_negative_delay_refused():
    with pytest.raises(ValueError, match="delay"):
        CommandSchedule(-1, PNS, PNS)


def test_a_missing_command_takes_the_entry_of_the_newest_plan_then_the_last_is_held():
    s = CommandSchedule(2, PNS, 10 * PNS, u_init=0.5)
    s.torque(0), s.torque(1)
    s.offer(0, 1.0, current_ns=0, plan=(1.1, 1.2, 1.3))       # u_0 and its plan of u_1, u_2, u_3
    assert s.torque(2) == (1.0, "command")
    # the controller stalls: the plan's entries act for samples 1, 2, 3, then its last is held
    assert [s.torque(k) for k in (3, 4, 5, 6)] == [(1.1, "planned"), (1.2, "planned"), (1.3, "planned"),
                                                   (1.3, "held")]
    # back: a command on time is applied as ever; one of a planned sample comes too late to act
    s.offer(5 * PNS, 5.0, current_ns=5 * PNS)
    assert s.offer(PNS, 9.0, current_ns=5 * PNS) == LATE
    assert s.torque(7) == (5.0, "command")
    assert s.offer(PNS, 9.0, current_ns=5 * PNS) == STALE
    assert (s.n["planned_steps"], s.n["held_steps"], s.n["deadline_misses"]) == (3, 1, 4)
    assert s.n["late_steps"] == s.n["zero_torque_steps"] == 0


def test_a_late_command_lends_its_plan_and_a_newer_one_without_a_plan_wins():
    s = CommandSchedule(2, PNS, 10 * PNS, u_init=0.0)
    s.torque(0), s.torque(1)
    s.offer(0, 1.0, current_ns=0, plan=(1.1, 1.2))
    assert s.torque(2) == (1.0, "command")
    assert s.torque(3) == (1.1, "planned")               # sample 1's command is late ...
    # ... and arrives with its own plan before tick 4, whose command (of sample 2) is missing too:
    # the newest information about sample 2 is the late command's plan, not the older one's
    assert s.offer(PNS, 2.0, current_ns=3 * PNS, plan=(2.2, 2.3)) == LATE
    assert s.torque(4) == (2.2, "planned")
    assert s.n["dropped_commands"] == 1                  # u_1 itself never acted
    # a newer command without a plan (another controller, or plan off): applied late, as before
    s.offer(3 * PNS, 3.0, current_ns=4 * PNS)
    assert s.torque(6) == (3.0, "late")                   # due: sample 4, missing
    assert s.torque(7) == (3.0, "held")


def test_a_plan_keeps_the_watchdog_of_the_command_that_carried_it():
    s = CommandSchedule(1, PNS, 3 * PNS, u_init=0.0)
    s.torque(0)
    s.offer(0, 1.0, current_ns=0, plan=(2.0, 3.0))
    assert s.torque(1) == (1.0, "command")
    # the plan's entries, then its last held until command 0 has outlived its own interval (1) by
    # more than 3 periods: the plan does not extend it
    assert [s.torque(k) for k in range(2, 7)] == [(2.0, "planned"), (3.0, "planned"), (3.0, "held"),
                                                  (0.0, "zero"), (0.0, "zero")]


def test_a_late_command_whose_plan_ends_before_the_sample_due_lends_its_last_entry():
    """Seen on the wall clock under a hog: a command published, then held up in its process for
    longer than its plan. Its own torque is for a sample long past; its plan's last entry is what
    it meant for the latest sample it planned."""
    s = CommandSchedule(2, PNS, 100 * PNS, u_init=0.0)
    s.torque(0), s.torque(1)
    s.offer(0, 1.0, current_ns=0, plan=(1.1, 1.2))
    assert [s.torque(k) for k in (2, 3, 4, 5)] == [(1.0, "command"), (1.1, "planned"), (1.2, "planned"),
                                                   (1.2, "held")]
    assert s.offer(PNS, 2.0, current_ns=5 * PNS, plan=(2.1, 2.2)) == LATE      # of sample 1, at tick 5
    assert s.torque(6) == (2.2, "late")            # due: sample 4; not u_1 = 2.0
    assert s.torque(7) == (2.2, "held")
    assert s.n["late_steps"] == 1
