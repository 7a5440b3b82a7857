"""dgbench: a benchmark for dynamic grasping meta-controllers."""

from .numerics import pin as _pin

_pin()  # before anything loads numpy: the libraries read their code paths when they load (numerics.py)

__version__ = "0.3.0"

# The gymnasium environment's one registration (dgbench/learning/env.py). `import dgbench`
# registers it, so `gym.make(ENV_ID)` works after it, and `gym.make("dgbench:" + ENV_ID)` with
# nothing imported (gymnasium imports the module before the id's lookup). pyproject.toml also
# names register_envs under the "gymnasium.envs" entry point group; gymnasium >= 1.0 does not
# read that group (gym and gymnasium < 1.0 did), so the import is what registers it.
ENV_ID = "dgbench/MetaControl-v0"
ENV_ENTRY_POINT = "dgbench.learning.env:MetaControlEnv"


def register_envs() -> None:
    """Register ``dgbench/MetaControl-v0`` with gymnasium (idempotent; a no-op without gymnasium).
    The environment's module is imported only by ``gym.make``."""
    try:
        import gymnasium
    except ImportError:
        return
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point=ENV_ENTRY_POINT)


register_envs()
