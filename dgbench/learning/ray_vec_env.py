"""The meta-controller's rollout workers as Ray actors: SB3's `VecEnv` over a Ray cluster.

Each actor builds one environment with the same factory as `SubprocVecEnv`'s workers and
answers the same commands with the same semantics (SB3's auto-reset: a finished episode's last
observation goes to ``info["terminal_observation"]`` and the next episode starts at once), so
training is the same whichever runs the environments (`dgbench train mc --executor ray`), and
a run resumes from its checkpoint with either. The pinned numerics reach the actors as in
`dgbench.ray_executor`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv


class _EnvActor:
    def __init__(self, factory: Callable):
        from stable_baselines3.common.vec_env.patch_gym import _patch_env

        self.env = _patch_env(factory())

    def spaces(self):
        return self.env.observation_space, self.env.action_space

    def reset(self, seed, options):
        return self.env.reset(seed=seed, **({"options": options} if options else {}))

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        done = terminated or truncated
        info["TimeLimit.truncated"] = truncated and not terminated
        reset_info = {}
        if done:
            info["terminal_observation"] = observation
            observation, reset_info = self.env.reset()
        return observation, reward, done, info, reset_info

    def get_attr(self, name):
        return self.env.get_wrapper_attr(name)

    def set_attr(self, name, value):
        setattr(self.env, name, value)

    def env_method(self, name, args, kwargs):
        return self.env.get_wrapper_attr(name)(*args, **kwargs)

    def is_wrapped(self, wrapper_class) -> bool:
        from stable_baselines3.common.env_util import is_wrapped

        return is_wrapped(self.env, wrapper_class)

    def close(self) -> None:
        self.env.close()


class RayVecEnv(VecEnv):
    """``len(factories)`` environments, one Ray actor (one CPU) each."""

    def __init__(self, factories: Sequence[Callable], address: str | None = None):
        from ..ray_executor import RayPool

        self._pool = RayPool(len(factories), address)
        ray = self._pool.connect()
        self._ray = ray
        remote = ray.remote(num_cpus=1, max_restarts=0)(_EnvActor)
        self.actors = [remote.remote(f) for f in factories]
        observation_space, action_space = ray.get(self.actors[0].spaces.remote())
        super().__init__(len(factories), observation_space, action_space)
        self._pending = None
        self.closed = False

    def _all(self, refs):
        return self._ray.get(list(refs))

    def reset(self):
        results = self._all(a.reset.remote(self._seeds[i], self._options[i]) for i, a in enumerate(self.actors))
        obs, self.reset_infos = zip(*results)
        self._reset_seeds()
        self._reset_options()
        return np.stack(obs)

    def step_async(self, actions: np.ndarray) -> None:
        self._pending = [a.step.remote(action) for a, action in zip(self.actors, actions)]

    def step_wait(self):
        results = self._all(self._pending)
        self._pending = None
        obs, rews, dones, infos, self.reset_infos = zip(*results)
        return np.stack(obs), np.stack(rews), np.stack(dones), infos

    def _targets(self, indices):
        return [self.actors[i] for i in self._get_indices(indices)]

    def get_attr(self, attr_name: str, indices=None) -> list:
        return self._all(a.get_attr.remote(attr_name) for a in self._targets(indices))

    def set_attr(self, attr_name: str, value, indices=None) -> None:
        self._all(a.set_attr.remote(attr_name, value) for a in self._targets(indices))

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list:
        return self._all(a.env_method.remote(method_name, method_args, method_kwargs) for a in self._targets(indices))

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return self._all(a.is_wrapped.remote(wrapper_class) for a in self._targets(indices))

    def close(self) -> None:
        if self.closed:
            return
        try:
            self._all(a.close.remote() for a in self.actors)
        finally:
            for a in self.actors:
                self._ray.kill(a, no_restart=True)
            self.closed = True
