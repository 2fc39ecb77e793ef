"""The run's policy constants (probe poll, probe timeout, reading freshness): one place to set them, the lab
file's ``timing:`` section, with located errors; a run's context takes them from there."""

import pytest
from test_lab_file import MINIMAL

from bt_lab.config.lab import Timing, loads_lab
from bt_lab.config.located import ConfigError
from bt_lab.tree.context import RunContext


def problems_of(text):
    with pytest.raises(ConfigError) as e:
        loads_lab(text, "lab.yaml")
    return [(p.line, p.col, p.message) for p in e.value.problems]


def test_the_defaults_are_the_contexts_defaults():
    lab = loads_lab(MINIMAL)
    assert lab.timing == Timing(probe_poll_s=10.0, probe_timeout_s=30.0, reading_fresh_s=5.0)
    ctx = RunContext(bench=None, skills=None, panda=None)
    assert (ctx.probe_poll_s, ctx.probe_timeout_s, ctx.reading_fresh_s) == (10.0, 30.0, 5.0)


def test_the_timing_section_sets_them_in_any_time_unit():
    lab = loads_lab(MINIMAL + "timing: {probe_poll: 1 min, probe_timeout: 45 s, reading_fresh: 0 s}\n")
    assert lab.timing == Timing(probe_poll_s=60.0, probe_timeout_s=45.0, reading_fresh_s=0.0)
    partial = loads_lab(MINIMAL + "timing:\n  probe_poll: 2 s\n")
    assert partial.timing == Timing(probe_poll_s=2.0)


def test_every_timing_problem_at_once_located_with_did_you_mean():
    line = MINIMAL.count("\n") + 1
    found = problems_of(MINIMAL + "timing:\n  probe_pol: 2 s\n  probe_timeout: 0 s\n  reading_fresh: 3 mL\n")
    assert [(ln, col) for ln, col, _ in found] == [(line + 1, 3), (line + 2, 18), (line + 3, 18)]
    assert "probe_poll" in found[0][2]  # did you mean
    assert "probe_timeout" in found[1][2] and "reading_fresh" in found[2][2]


def test_a_session_context_takes_the_labs_timing(tmp_path):
    from bt_lab.run.session import context_timing

    lab = loads_lab(MINIMAL + "timing: {probe_poll: 3 s, probe_timeout: 4 s, reading_fresh: 1 s}\n")
    assert context_timing(lab) == {"probe_poll_s": 3.0, "probe_timeout_s": 4.0, "reading_fresh_s": 1.0}


def test_a_poll_or_timeout_too_short_for_a_probe_to_answer_is_refused_located():
    """`probe_poll: 1 ns` was taken: a wait then asked for a tick every nanosecond of the clock, and never
    ended. A poll is at least 100 ms and a probe's timeout at least 1 s (a Go Direct probe answers over
    Bluetooth in tens of milliseconds, and samples once a second by default)."""
    line = MINIMAL.count("\n") + 1
    found = problems_of(MINIMAL + "timing:\n  probe_poll: 1 ns\n  probe_timeout: 200 ms\n")
    assert found == [(line + 1, 15, "timing probe_poll must not be less than 0.1 s, got 1 ns"),
                     (line + 2, 18, "timing probe_timeout must not be less than 1 s, got 200 ms")]
    lab = loads_lab(MINIMAL + "timing: {probe_poll: 100 ms, probe_timeout: 1 s}\n")
    assert (lab.timing.probe_poll_s, lab.timing.probe_timeout_s) == (0.1, 1.0)
