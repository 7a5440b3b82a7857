"""An agent's error text is quoted as its own and never decides whom an error row names: an agent
that raises "agent 'bo': boom", or an AgentError naming 'bo', gets a row naming itself."""

import json

import pytest

from dgbench.api import Agent, AgentError
from dgbench.api.errors import quote, raised
from dgbench.pipeline.episode import run_episode
from dgbench.scenario.format import Trial
from dgbench.scenario.grasps import load_grasps
from dgbench.scenario.setups import HOME
from dgbench.scenario.trajectory import TrajectoryParams

FRAME = "agent 'bo': boom"  # what a submitter would write to shift the blame onto the 'bo' baseline


class BlamesBo(Agent):
    name = "blames_bo"

    def __init__(self, how: str = "text"):
        self.how = how

    def act(self, obs):
        if self.how == "agent_error":
            raise AgentError("bo", "boom")
        raise RuntimeError(FRAME + '" (closes the quote)\nagent \'bo\': again')


def _episode_error(how: str) -> str:
    trial = Trial(0, 7, "tomato_soup_can", 0.0, TrajectoryParams("linear", 0.0, 0.5, 1.0, 1, 0.03), (), tuple(HOME))
    r = run_episode("test", trial, BlamesBo(how), "mine", load_grasps()["tomato_soup_can"])
    assert r.trial.outcome == "error"
    return r.trial.error


@pytest.mark.parametrize("how", ["text", "agent_error"])
def test_an_error_row_names_the_runners_label_and_quotes_the_agents_text(how):
    error = _episode_error(how)
    assert error.startswith("agent 'mine': act() raised "), error
    said = error.split(": ", 1)[1].split(": ", 1)[1].rsplit(" (", 1)[0]  # the quoted part, before "(file:line)"
    assert said.startswith('"') and said.endswith('"'), error
    assert "agent 'bo'" in json.loads(said)  # the text is kept, inside the quote only
    assert "agent 'bo'" not in error.replace(said, ""), error
    assert "\n" not in error  # a line break cannot start a line that looks like another row's verdict


def test_an_agent_error_raised_in_init_is_quoted_under_the_resolved_name(monkeypatch):
    import dgbench.plugins as plugins

    class InitBlames(Agent):
        def __init__(self):
            raise AgentError("bo", "boom")

        def act(self, obs):
            raise AssertionError

    monkeypatch.setattr(plugins, "resolve", lambda spec: plugins.AgentSource("mine", InitBlames, "test"))
    with pytest.raises(AgentError) as e:
        plugins.make_agent("mine")
    assert e.value.agent == "mine" and str(e.value).startswith("agent 'mine': __init__() raised AgentError: \"agent 'bo': boom\" (")


def test_quote_cannot_be_closed_from_inside():
    for said in ['a" b', "a\\", "line\nagent 'x': y", "a\u2028b\x85c\u2029\x1ed\re"]:
        value, end = json.JSONDecoder().raw_decode(quote(said))  # the first string literal ends at the end
        assert value == said and end == len(quote(said)) and len(quote(said).splitlines()) == 1
    try:
        raise type("agent 'bo': X", (Exception,), {})("boom")
    except Exception as e:
        text = raised("act", e)
    assert text.startswith("act() raised \"agent 'bo': X\": \"boom\" ("), text  # a crafted class name is quoted too



BLAMES = '''
from dgbench.api import AgentError
from dgbench_agents.fixed import FixedAgent


class Blames(FixedAgent):
    def __init__(self, look_ahead: float, time_budget: float, how: str):
        super().__init__(look_ahead, time_budget)
        self.how = how

    def reset(self, info):
        if self.how == "reset":
            raise AgentError("bo", "boom")

    def act(self, obs):
        if self.how == "agent_error":
            raise AgentError("bo", "boom")
        if self.how == "text":
            raise RuntimeError("agent 'bo': boom")
        return super().act(obs)
'''


@pytest.mark.parametrize("how", ["text", "agent_error", "reset"])
def test_sandboxed_and_in_process_rows_name_the_agent_itself_and_agree(how, tmp_path):
    from dgbench.isolation.host import prepare
    from dgbench.plugins import prepare_agent
    from dgbench.runner import LocalPool, RunSpec

    path = tmp_path / "blames.py"
    path.write_text(BLAMES)
    params = {"look_ahead": 2.0, "time_budget": 0.2, "how": how}
    errors = {}
    for mode, make in (("sandbox", prepare), ("none", prepare_agent)):
        spec = make(f"{path}:Blames", params)
        (out,) = LocalPool(1).run(RunSpec("blocks_3_6", spec, agent_process=mode), [0])
        errors[mode] = out.row.error or ""
        call = "reset" if how == "reset" else "act"
        assert out.row.outcome == "error" and errors[mode].startswith(f"agent '{spec.label}': {call}() raised "), (mode, errors[mode])
        assert "\"agent 'bo': boom\"" in errors[mode], (mode, errors[mode])
    assert errors["sandbox"] == errors["none"]
