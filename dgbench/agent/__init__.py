"""The agent API's name up to 0.3: ``dgbench.agent`` is now `dgbench.api`.

Kept for one release so that plugins written against 0.3 still import (``from dgbench.agent
import Agent`` and its submodules, e.g. ``dgbench.agent.observation``); they are the very same
modules, so classes and isinstance checks agree. New code imports `dgbench.api`.
"""

import importlib
import sys
import warnings

from dgbench.api import *  # noqa: F403
from dgbench.api import __all__  # noqa: F401

warnings.warn("dgbench.agent is now dgbench.api; the old name goes in the next release", DeprecationWarning, stacklevel=2)

# The old submodule names, bound to the new modules (episode was renamed episode_info).
for _old, _new in {"base": "base", "episode": "episode_info", "errors": "errors", "label": "label",
                   "observation": "observation", "params": "params", "tools": "tools", "tuned": "tuned"}.items():
    sys.modules[f"{__name__}.{_old}"] = importlib.import_module(f"dgbench.api.{_new}")
del _old, _new
