"""Registration of the ``mplib/Primitive*-v0`` gymnasium ids, without importing gymnasium early.

``import sim`` must stay cheap: the ``mplib`` command line imports ``sim._cli`` to build its parser, and
``mplib --help`` may load neither gymnasium nor highway-env. So ``import sim`` registers the ids at once when
gymnasium is already imported, and otherwise as soon as gymnasium finishes importing (a one-shot import
hook). Either import order works: ``import sim; import gymnasium`` and ``import gymnasium; import sim``.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import sys
import warnings
from types import ModuleType
from typing import Any

from sim._scenarios import SCENARIOS

__all__ = ["ENV_IDS", "register_envs", "register_when_gymnasium_loads"]

#: gymnasium id (namespace ``mplib``) -> underlying highway-env id.
ENV_IDS: dict[str, str] = {s.gym_id: s.env_id for s in SCENARIOS.values()}


def register_envs() -> None:
    """Register the ``mplib/Primitive*-v0`` ids, and the same names without namespace.

    The un-namespaced copies make ``gymnasium.make("sim:PrimitiveHighway-v0")`` work: gymnasium
    imports the module before ``:`` and looks the rest up as an id (``"sim:mplib/PrimitiveHighway-v0"``
    works as well). Idempotent.
    """
    import gymnasium as gym

    for gym_id, env_id in ENV_IDS.items():
        for name in (gym_id, gym_id.split("/", 1)[1]):
            if name in gym.registry:
                continue
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                gym.register(id=name, entry_point="sim._envs:PrimitiveEnv", kwargs={"env_id": env_id},
                             disable_env_checker=False)


class _RegisterAfterGymnasium(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Import hook that runs :func:`register_envs` once gymnasium's own import has finished."""

    def __init__(self) -> None:
        self._loader: Any = None

    def find_spec(self, fullname: str, path: Any, target: ModuleType | None = None
                  ) -> importlib.machinery.ModuleSpec | None:
        if fullname != "gymnasium":
            return None
        sys.meta_path.remove(self)  # one shot; also keeps the lookup below from finding us again
        spec = importlib.machinery.PathFinder.find_spec(fullname, path)
        if spec is None or spec.loader is None:
            return spec
        self._loader = spec.loader
        spec.loader = self
        return spec

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType | None:
        return self._loader.create_module(spec)

    def exec_module(self, module: ModuleType) -> None:
        self._loader.exec_module(module)
        register_envs()


def register_when_gymnasium_loads() -> None:
    """Register now if gymnasium is imported, else as soon as it is."""
    if "gymnasium" in sys.modules:
        register_envs()
    elif not any(isinstance(f, _RegisterAfterGymnasium) for f in sys.meta_path):
        sys.meta_path.insert(0, _RegisterAfterGymnasium())
