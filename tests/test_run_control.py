"""The agent's run control (rig.agent.run_control.decide) as a table: every command in every state."""

import typing

import pytest

from rig.agent.run_control import ACTIONS, DISK_FULL_REFUSAL, Effect, RunState, decide
from rig.messages import AgentStatus, ExperimentCommand

S = RunState
E = Effect
R = "refused"

# (action, state) -> with no setting named / with the current setting named / with another setting named:
# an Effect and the state after it (None: BEGIN's own outcome, running or finished), or R.
TABLE = {
    ("start", S.IDLE): ((E.BEGIN, None), (E.BEGIN, None), (E.BEGIN, None)),
    ("start", S.RUNNING): (R, R, R),
    ("start", S.PAUSED): ((E.UNPAUSE, S.RUNNING), (E.UNPAUSE, S.RUNNING), R),
    ("start", S.STOPPED): ((E.BEGIN, None), (E.BEGIN, None), (E.BEGIN, None)),
    ("start", S.FINISHED): ((E.BEGIN, None), (E.BEGIN, None), (E.BEGIN, None)),
    ("start", S.DISK_FULL): (R, R, R),
    ("pause", S.IDLE): (R, R, R),
    ("pause", S.RUNNING): ((E.PAUSE, S.PAUSED), (E.PAUSE, S.PAUSED), (E.PAUSE, S.PAUSED)),
    ("pause", S.PAUSED): (R, R, R),
    ("pause", S.STOPPED): (R, R, R),
    ("pause", S.FINISHED): (R, R, R),
    ("pause", S.DISK_FULL): (R, R, R),
    ("resume", S.IDLE): (R, R, R),
    ("resume", S.RUNNING): (R, R, R),
    ("resume", S.PAUSED): ((E.UNPAUSE, S.RUNNING), (E.UNPAUSE, S.RUNNING), (E.UNPAUSE, S.RUNNING)),
    ("resume", S.STOPPED): (R, R, R),
    ("resume", S.FINISHED): (R, R, R),
    ("resume", S.DISK_FULL): (R, R, R),
    ("stop", S.IDLE): (R, R, R),
    ("stop", S.RUNNING): ((E.STOP, S.STOPPED), (E.STOP, S.STOPPED), (E.STOP, S.STOPPED)),
    ("stop", S.PAUSED): ((E.STOP, S.STOPPED), (E.STOP, S.STOPPED), (E.STOP, S.STOPPED)),
    ("stop", S.STOPPED): (R, R, R),
    ("stop", S.FINISHED): (R, R, R),
    ("stop", S.DISK_FULL): (R, R, R),
    ("setting", S.IDLE): (R, (E.CHOOSE_SETTING, S.IDLE), (E.CHOOSE_SETTING, S.IDLE)),
    ("setting", S.RUNNING): (R, (E.CHOOSE_SETTING, S.RUNNING), R),
    ("setting", S.PAUSED): (R, (E.CHOOSE_SETTING, S.PAUSED), R),
    ("setting", S.STOPPED): (R, (E.CHOOSE_SETTING, S.STOPPED), (E.CHOOSE_SETTING, S.STOPPED)),
    ("setting", S.FINISHED): (R, (E.CHOOSE_SETTING, S.FINISHED), (E.CHOOSE_SETTING, S.FINISHED)),
    ("setting", S.DISK_FULL): (R, R, R),
}


def test_the_table_covers_every_command_in_every_state_and_the_states_are_the_bus_schemas():
    assert set(TABLE) == {(a, s) for a in ACTIONS for s in RunState}
    assert set(ACTIONS) == set(typing.get_args(typing.get_type_hints(ExperimentCommand)["action"]))
    assert {s.value for s in RunState} == set(typing.get_args(typing.get_type_hints(AgentStatus)["state"]))


@pytest.mark.parametrize(("action", "state"), list(TABLE))
def test_each_command_in_each_state(action, state):
    for wanted, expected in zip((None, "a", "b"), TABLE[action, state]):
        got = decide(action, state, setting="a", wanted=wanted, trial=7)
        if expected == R:
            assert got.refused and got.effect is None, (action, state, wanted, got)
            if state.active:
                assert "trial 7" in got.refused or "already" in got.refused or "no setting" in got.refused
        else:
            assert got.refused is None and (got.effect, got.state) == expected, (action, state, wanted, got)


def test_a_full_disk_refuses_every_command_before_anything_else():
    for action in (*ACTIONS, "bogus"):
        assert decide(action, S.DISK_FULL, setting="a", unusable="unknown setting 'x'").refused == DISK_FULL_REFUSAL


def test_an_unusable_setting_is_refused_with_its_reason_in_any_other_state():
    for state in set(RunState) - {S.DISK_FULL}:
        assert (
            decide("start", state, setting="a", unusable="the live agent cannot run 'credit'").refused
            == "the live agent cannot run 'credit'"
        )


def test_refusals_say_why_and_what_to_do():
    assert "stop it first" in decide("setting", S.RUNNING, setting="a", wanted="b", trial=3).refused
    assert "a run of a is running at trial 3" in decide("start", S.RUNNING, setting="a", trial=3).refused
    assert "start begins a new one" in decide("resume", S.STOPPED, setting="a").refused
    assert "the agent is finished" in decide("stop", S.FINISHED, setting="a").refused
    unknown = decide("fly", S.IDLE, setting="a").refused
    assert "unknown action 'fly'" in unknown and "start, pause, resume, stop, setting" in unknown


def test_a_replayed_command_is_answered_by_the_state_it_left():
    """The same command twice (a retry, a double key press): the second one is refused, nothing done twice."""
    for action, state in (("pause", S.RUNNING), ("resume", S.PAUSED), ("stop", S.RUNNING)):
        first = decide(action, state, setting="a")
        assert first.refused is None
        assert decide(action, first.state, setting="a").refused is not None
