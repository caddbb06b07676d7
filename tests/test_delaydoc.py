"""docs/RESULTS.md's computational-delay section: the MPC with delay compensation keeps the paper's
claims (0 rebounds, impacts < 1 rad/s) with delays 1 and 2 on both paper scenarios, and up to 8
(2 ms) among the longer delays; the section
replaces itself in the page and keeps the others."""
from backlash_tools import delaydoc


def test_delay_section_goal_and_update():
    r = delaydoc.measure()
    for name in delaydoc.SCENARIOS:
        for n in (1, 2):
            m = r[(name, "MPC paper-tuned, compensated", n)]
            assert m["rebounds"] == 0 and m["max_impact_speed"] < 1.0, (name, n)
            assert r[(name, "PI conditional_integration", n)]["rebounds"] > 0
        assert r[(name, "MPC paper-tuned, not compensated", 2)]["rebounds"] > 0
    # the longer delays: the claims up to 8 samples (2 ms, the hog's bursts in docs/BENCHMARKS.md)
    # on both scenarios; 16 (4 ms) is too long for both
    assert delaydoc.longest(r) >= 8
    assert all(not delaydoc.holds(r[(name, "MPC paper-tuned, compensated", 16)]) for name in delaydoc.SCENARIOS)
    text = delaydoc.section(r)
    assert f"up to a delay of {delaydoc.longest(r)} samples" in text and "| 16 | 4 |" in text
    assert text.startswith(delaydoc.HEADING) and "**Goal**" in text and ": met;" in text
    page = "# R\n\n## A\n\na\n\n" + delaydoc.HEADING + "\n\nstale-section-text\n\n## B\n\nb\n"
    new = delaydoc.update(page, text)
    assert "stale-section-text" not in new and "## A\n\na" in new and new.rstrip().endswith("## B\n\nb")
    assert new.count(delaydoc.HEADING) == 1
    assert delaydoc.update("# R\n", text).endswith(text.rstrip("\n") + "\n")
