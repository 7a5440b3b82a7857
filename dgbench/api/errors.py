"""The one exception an agent's misbehaviour turns into, so runners can record it per trial.

Attribution is the benchmark's: the agent named in an error is the label the runner knows it by,
never a name found in what the agent's code raised or sent; what the agent's code said is quoted
(`quote`), so that text such as "agent 'bo': ..." reads as its words, not as a verdict on another.
"""

from __future__ import annotations

import json
import traceback


class AgentError(Exception):
    """An agent that cannot be found, built, or whose action cannot be used; names the agent."""

    def __init__(self, agent: str, message: str):
        self.agent = agent
        self.message = message
        super().__init__(f"agent '{agent}': {message}")


def quote(said: object) -> str:
    """An agent's own text inside a benchmark message: in double quotes, its quotes, backslashes and
    line breaks escaped, so it can neither close the quote nor pass for the benchmark's words."""
    text = json.dumps(str(said), ensure_ascii=False)  # escapes every control character
    return text.translate(_LINE_BREAKS)  # and the Unicode line breaks JSON leaves as they are


_LINE_BREAKS = {c: f"\\u{c:04x}" for c in (0x85, 0x2028, 0x2029)}


def raised(call: str, e: BaseException) -> str:
    """What an error row says of an exception the agent's `call` ("reset", "act", "__init__")
    raised: its type, its text quoted, where it was raised; the same wording in-process and in the
    agent's own process. An AgentError the agent's code raises itself is one of these too."""
    tb = traceback.extract_tb(e.__traceback__)
    where = f" ({tb[-1].filename}:{tb[-1].lineno})" if tb else ""
    kind = type(e).__name__
    return f"{call}() raised {kind if kind.isidentifier() else quote(kind)}: {quote(e)}{where}"
