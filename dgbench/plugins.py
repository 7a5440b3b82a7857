"""Finding agents by name or file, and building them from ``--param k=v`` text.

An agent spec is either

* a name, looked up among the entry points of group ``dgbench.agents`` of the installed
  distributions (dgbench's built-ins are registered the same way as third-party plugins:
  ``[project.entry-points."dgbench.agents"] my_agent = "my_pkg.module:MyAgent"``), or
* ``path/to/file.py:ClassName``: the file is imported as a module of its own, named
  ``_dgbench_agent_file_<hash of the absolute path>``, so two files never clash and a
  worker process that resolves the same spec gets the same module name. The file's folder
  is not added to ``sys.path``. Runners should pass the spec text (`AgentSpec`) to
  workers, not the class.

Parameter text is converted by the ``__init__`` annotation of the parameter (``float``,
``int``, ``bool``, ``str``, ``X | None``), else by the type of its default, else by the
look of the text (``true``/``false``, integer, float, otherwise text).
"""

from __future__ import annotations

import hashlib
import importlib.metadata as metadata
import importlib.util
import inspect
import re
import sys
import types
import typing
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from .api.base import Agent
from .api.errors import AgentError, quote, raised
from .api.label import agent_label

GROUP = "dgbench.agents"
FILE_FORM = "path/to/file.py:ClassName"
_TRUE, _FALSE = ("true", "1", "yes", "on"), ("false", "0", "no", "off")
_INT = re.compile(r"[+-]?\d+")


@dataclass(frozen=True)
class AgentSource:
    """Where an agent class comes from; ``cls`` is None and ``error`` says why when it cannot load."""

    name: str
    cls: type | None
    origin: str  # "entry point dgbench.agents from distribution X 1.0" or "file path /abs/file.py"
    error: str | None = None

    @property
    def summary(self) -> str:
        """The first line of the class's own docstring (not inherited from `Agent`)."""
        doc = inspect.cleandoc(self.cls.__doc__ or "") if self.cls is not None else ""
        return doc.splitlines()[0] if doc else ""


@dataclass(frozen=True)
class ParamSpec:
    """One ``__init__`` keyword parameter of an agent."""

    name: str
    type: str  # the annotation as text, "" when there is none
    required: bool
    default: object = None

    def __str__(self) -> str:
        text = f"{self.name}: {self.type}" if self.type else self.name
        return text if self.required else f"{text} = {self.default!r}"


def _check_class(cls: object, name: str, where: str) -> type:
    if not isinstance(cls, type):
        raise AgentError(name, f"{where} is a {type(cls).__qualname__}, not a class")
    missing = [m for m in ("reset", "act") if not callable(getattr(cls, m, None))]
    if missing:
        raise AgentError(name, f"{where} ({cls.__qualname__}) has no {' or '.join(missing)}() method, so it is not an agent")
    return cls


def _origin(ep: metadata.EntryPoint) -> str:
    dist = getattr(ep, "dist", None)
    return f"entry point {GROUP} from distribution {dist.name} {dist.version}" if dist else f"entry point {GROUP}"


def _entry_points() -> dict[str, list[metadata.EntryPoint]]:
    """Entry points by name; the same target declared twice (e.g. two installs) counts once."""
    found: dict[str, list[metadata.EntryPoint]] = {}
    for ep in metadata.entry_points(group=GROUP):
        same = found.setdefault(ep.name, [])
        if all(e.value != ep.value for e in same):
            same.append(ep)
    return found


def _from_entry_points(name: str, eps: list[metadata.EntryPoint]) -> AgentSource:
    if len(eps) > 1:
        choices = "; ".join(f"{e.value} ({_origin(e)})" for e in eps)
        raise AgentError(name, f"ambiguous: several entry points of that name: {choices}; uninstall one")
    (ep,) = eps
    try:
        cls = ep.load()
    except Exception as e:
        raise AgentError(name, f"entry point '{ep.value}' ({_origin(ep)}) failed to load: {type(e).__name__}: {e}") from e
    return AgentSource(name, _check_class(cls, name, f"entry point '{ep.value}'"), _origin(ep))


def _module_for(path: Path, spec_text: str) -> types.ModuleType:
    module_name = "_dgbench_agent_file_" + hashlib.sha256(str(path).encode()).hexdigest()[:16]
    if module_name in sys.modules:
        return sys.modules[module_name]
    spec = importlib.util.spec_from_file_location(module_name, path)
    if spec is None or spec.loader is None:
        raise AgentError(spec_text, f"cannot import {path} as a Python module")
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module  # before exec: dataclasses and pickling look it up
    try:
        spec.loader.exec_module(module)
    except Exception as e:
        del sys.modules[module_name]
        raise AgentError(spec_text, f"importing {path} failed: {type(e).__name__}: {e}") from e
    return module


def _from_file(spec_text: str) -> AgentSource:
    file_text, _, class_name = spec_text.rpartition(":")
    if not file_text.endswith(".py") or not class_name.isidentifier():
        raise AgentError(spec_text, f"a spec with ':' must have the form {FILE_FORM}")
    path = Path(file_text).expanduser().resolve()
    if not path.is_file():
        raise AgentError(spec_text, f"no such file: {path}")
    module = _module_for(path, spec_text)
    cls = getattr(module, class_name, None)
    if cls is None:
        here = sorted(
            n for n, v in vars(module).items()
            if isinstance(v, type) and v.__module__ == module.__name__ and callable(getattr(v, "act", None))
        )
        raise AgentError(spec_text, f"{path} defines no '{class_name}'; agent classes there: {', '.join(here) or 'none'}")
    cls = _check_class(cls, spec_text, f"{path}:{class_name}")
    return AgentSource(getattr(cls, "name", "") or class_name, cls, f"file path {path}")


def resolve(spec: str) -> AgentSource:
    """The agent class for an entry-point name or ``path/to/file.py:ClassName``; AgentError if none."""
    if ":" in spec:
        return _from_file(spec)
    eps = _entry_points()
    if spec in eps:
        return _from_entry_points(spec, eps[spec])
    known = ", ".join(sorted(eps)) or "none installed"
    raise AgentError(
        spec, f"unknown agent. Known agents (entry points {GROUP}): {known}. A class in a file: --agent {FILE_FORM}"
    )


def list_agents() -> list[AgentSource]:
    """Every agent registered as an entry point, sorted by name; broken ones carry their error."""
    out = []
    for name, eps in sorted(_entry_points().items()):
        try:
            out.append(_from_entry_points(name, eps))
        except AgentError as e:
            out.append(AgentSource(name, None, "; ".join(_origin(ep) for ep in eps), e.message))
    return out


def _accepted(cls: type) -> tuple[list[inspect.Parameter], bool, dict]:
    try:
        sig = inspect.signature(cls)
    except (TypeError, ValueError):
        return [], True, {}
    params = [p for p in sig.parameters.values() if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
    var_kw = any(p.kind == p.VAR_KEYWORD for p in sig.parameters.values())
    try:
        hints = typing.get_type_hints(cls.__init__)
    except Exception:
        hints = {}
    return params, var_kw, hints


def _type_text(p: inspect.Parameter, hints: dict) -> str:
    hint = hints.get(p.name, p.annotation)
    if hint is inspect.Parameter.empty:
        return ""
    return hint.__name__ if isinstance(hint, type) else str(hint).replace("typing.", "")


def agent_parameters(cls: type) -> tuple[ParamSpec, ...]:
    """The keyword parameters an agent class accepts, from its ``__init__`` signature."""
    params, _, hints = _accepted(cls)
    return tuple(
        ParamSpec(p.name, _type_text(p, hints), p.default is p.empty, None if p.default is p.empty else p.default)
        for p in params
    )


def _guess(text: str) -> object:
    low = text.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    if _INT.fullmatch(text.strip()):
        return int(text)
    try:
        return float(text)
    except ValueError:
        return text


def _convert(text: str, target: object) -> object:
    """Text to ``target`` (a type or Optional); raises ValueError with what was expected."""
    args = typing.get_args(target)
    if typing.get_origin(target) in (typing.Union, types.UnionType):
        if type(None) in args and text.strip().lower() in ("none", "null"):
            return None
        rest = [a for a in args if a is not type(None)]
        target = rest[0] if len(rest) == 1 else None
    if target is bool:
        low = text.strip().lower()
        if low not in _TRUE + _FALSE:
            raise ValueError(f"expected a boolean ({'/'.join(_TRUE)} or {'/'.join(_FALSE)})")
        return low in _TRUE
    if target is int:
        if not _INT.fullmatch(text.strip()):
            raise ValueError("expected an integer")
        return int(text)
    if target is float:
        try:
            return float(text)
        except ValueError:
            raise ValueError("expected a number") from None
    if target is str:
        return text
    return _guess(text)


def parse_param_args(items: Iterable[str]) -> dict[str, str]:
    """``["k=v", ...]`` (the CLI's repeated ``--param``) -> ``{k: v}``; ValueError on a bad or repeated key."""
    out: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key.isidentifier():
            raise ValueError(f"--param {item!r}: expected key=value with a Python identifier as key")
        if key in out:
            raise ValueError(f"--param {key} given twice")
        out[key] = value
    return out


def convert_params(source: AgentSource, params: Mapping[str, object]) -> dict[str, object]:
    """``params`` (text, or values already typed) as the keyword arguments of ``source.cls``."""
    if source.cls is None:
        raise AgentError(source.name, source.error or "cannot be loaded")
    accepted, var_kw, hints = _accepted(source.cls)
    by_name = {p.name: p for p in accepted}
    specs = ", ".join(str(s) for s in agent_parameters(source.cls)) or "none"
    out: dict[str, object] = {}
    for key, value in params.items():
        p = by_name.get(key)
        if p is None and not var_kw:
            raise AgentError(source.name, f"unknown parameter '{key}'; accepted parameters: {specs}")
        if not isinstance(value, str):
            out[key] = value
            continue
        target = hints.get(key)
        if target is None and p is not None and p.default is not p.empty and p.default is not None:
            target = type(p.default)
        try:
            out[key] = _convert(value, target)
        except ValueError as e:
            raise AgentError(source.name, f"parameter {key}={value!r}: {e}") from None
    missing = [p.name for p in accepted if p.default is p.empty and p.name not in out]
    if missing:
        given = " ".join(f"--param {m}=..." for m in missing)
        raise AgentError(
            source.name, f"missing required parameter(s) {', '.join(missing)} ({given}); accepted parameters: {specs}"
        )
    return out


def make_agent(spec: str, params: Mapping[str, object] | None = None) -> Agent:
    """Resolves ``spec`` and builds the agent with ``params``; every failure is an AgentError naming it."""
    source = resolve(spec)
    kwargs = convert_params(source, params or {})
    try:
        return source.cls(**kwargs)
    except (TypeError, ValueError) as e:  # its text is the agent's (its own check) or Python's: quoted
        given = f"parameters {kwargs}: " if kwargs else ""
        raise AgentError(source.name, f"{given}{quote(e)}") from e
    except Exception as e:  # noqa: BLE001  (an agent's own bug in __init__, an AgentError naming anyone: named, not a traceback)
        raise AgentError(source.name, raised("__init__", e)) from e


@dataclass(frozen=True)
class AgentSpec:
    """A resolved, validated agent choice: what a runner sends to its workers and names results by.

    Plain data (picklable): a worker rebuilds the agent with `build`, resolving ``spec`` in
    its own process.
    """

    spec: str  # as given: entry-point name or path/to/file.py:ClassName
    name: str
    params: tuple[tuple[str, object], ...]  # converted keyword arguments, sorted by key
    origin: str
    identity: str = ""  # the class and a digest of its module's source: a run resumes only the same agent

    @property
    def label(self) -> str:
        """The results file name (see `dgbench.api.label`)."""
        return agent_label(self.name, dict(self.params))

    def build(self) -> Agent:
        return make_agent(self.spec, dict(self.params))


def identity(cls: type) -> str:
    """``module.Class sha256:<12 hex>`` of the class's module source: two agents of one name
    from different code (a plugin named like a built-in, an edited agent) are not the same."""
    import hashlib

    try:
        source = Path(inspect.getfile(cls)).read_bytes()
    except (OSError, TypeError):  # defined where no file holds it (an interactive session)
        source = b""
    return f"{cls.__module__}.{cls.__qualname__} sha256:{hashlib.sha256(source).hexdigest()[:12]}"


def static_identity(spec: str) -> str:
    """`identity` of the agent ``spec`` names, found without importing its module (so without
    running its code): what a driver records when the agent itself loads only in its confined
    process. "" when the module's file cannot be found that way."""
    import hashlib
    from importlib.machinery import PathFinder

    if ":" in spec:
        file_text, _, attr = spec.rpartition(":")
        path = Path(file_text).expanduser().resolve()
        module = "_dgbench_agent_file_" + hashlib.sha256(str(path).encode()).hexdigest()[:16]
        origin = path if path.is_file() else None
    else:
        eps = _entry_points().get(spec, [])
        if len(eps) != 1:
            return ""
        module, _, attr = eps[0].value.partition(":")
        parts, found = module.split("."), None
        try:
            found = importlib.util.find_spec(parts[0])  # a top-level name: nothing is executed
            for i in range(1, len(parts)):
                if found is None or found.submodule_search_locations is None:
                    found = None
                    break
                found = PathFinder.find_spec(".".join(parts[: i + 1]), list(found.submodule_search_locations))
        except (ImportError, ValueError):
            found = None
        origin = Path(found.origin) if found is not None and found.origin and Path(found.origin).is_file() else None
    if origin is None:
        return ""
    return f"{module}.{attr.strip()} sha256:{hashlib.sha256(origin.read_bytes()).hexdigest()[:12]}"


def prepare_agent(spec: str, params: Mapping[str, object] | None = None, check: bool = True) -> AgentSpec:
    """Resolves and converts once, up front; with ``check`` also builds (and closes) one instance,
    so that bad parameters fail before a run starts rather than in every worker."""
    source = resolve(spec)
    kwargs = convert_params(source, params or {})
    chosen = AgentSpec(spec, source.name, tuple(sorted(kwargs.items())), source.origin, identity(source.cls))
    if check:
        agent = chosen.build()
        close = getattr(agent, "close", None)
        if callable(close):
            close()
    return chosen
