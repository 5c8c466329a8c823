"""Find forcing functions through entry points; report broken or clashing plugins by name."""

from __future__ import annotations

import functools
from dataclasses import dataclass
from importlib import metadata
from typing import Any

from pydantic import ValidationError

from pilotsim.errors import PilotsimError, describe_validation_error

GROUP = "pilotsim.forcing_functions"


@dataclass(frozen=True)
class PluginInfo:
    name: str
    distribution: str
    version: str
    target: str  # "module:attr"
    cls: type | None = None


@dataclass(frozen=True)
class PluginProblem:
    name: str
    distribution: str
    reason: str


def _dist(ep: metadata.EntryPoint) -> tuple[str, str]:
    dist = getattr(ep, "dist", None)
    if dist is None:
        return "unknown", "unknown"
    return dist.metadata["Name"] or "unknown", dist.version or "unknown"


def _entry_points(group: str) -> list[metadata.EntryPoint]:
    return list(metadata.entry_points(group=group))


def load_group(group: str, check) -> tuple[dict[str, PluginInfo], list[PluginProblem]]:
    """Load every entry point of ``group``. ``check(obj)`` returns None or the reason it is unusable.

    A plugin that fails to import or to pass ``check`` is a problem, not a crash; a name offered by
    two distributions is refused for both, so the user sees the clash instead of a silent choice.
    """
    found: dict[str, list[PluginInfo]] = {}
    problems: list[PluginProblem] = []
    seen: set[tuple[str, str, str]] = set()
    for ep in _entry_points(group):
        dist, version = _dist(ep)
        key = (ep.name, dist, ep.value)
        if key in seen:  # the same distribution seen twice on sys.path
            continue
        seen.add(key)
        try:
            obj = ep.load()
        except Exception as exc:  # a plugin's import can fail in any way
            problems.append(PluginProblem(ep.name, dist, f"failed to load: {type(exc).__name__}: {exc}"))
            continue
        reason = check(obj)
        if reason:
            problems.append(PluginProblem(ep.name, dist, reason))
            continue
        found.setdefault(ep.name, []).append(PluginInfo(ep.name, dist, version, ep.value, obj))
    plugins: dict[str, PluginInfo] = {}
    for name, infos in found.items():
        if len(infos) == 1:
            plugins[name] = infos[0]
        else:
            who = " and ".join(f"{i.distribution} {i.version} ({i.target})" for i in infos)
            for i in infos:
                problems.append(PluginProblem(name, i.distribution, f"name clash: {name!r} is provided by {who}"))
    return plugins, problems


def class_check(*attrs: str):
    """A ``check`` for load_group: the object must be a class defining ``attrs``."""

    def check(obj: Any) -> str | None:
        if not isinstance(obj, type):
            return "is not a class"
        for attr in attrs:
            if not hasattr(obj, attr):
                return f"does not define {attr!r}"
        return None

    return check


def lookup(plugins: dict[str, PluginInfo], problems, name: str, what: str) -> type:
    """The class of plugin ``name``, or a one-line error saying why it is unusable or unknown."""
    if name in plugins:
        return plugins[name].cls  # type: ignore[return-value]
    for p in problems:
        if p.name == name:
            raise PilotsimError(f"{what} {name!r} is unusable: {p.reason}")
    raise PilotsimError(f"unknown {what} {name!r} (available: {', '.join(sorted(plugins)) or 'none'})")


@functools.lru_cache(maxsize=None)
def discover() -> tuple[dict[str, PluginInfo], tuple[PluginProblem, ...]]:
    """All forcing-function plugins, and the problems met loading them (cached per process)."""
    plugins, problems = load_group(GROUP, class_check("Params", "signal"))
    return plugins, tuple(problems)


def get_class(name: str) -> type:
    return lookup(*discover(), name, "forcing function")


def create(name: str, params: dict[str, Any] | None = None):
    """An instance of forcing function ``name``: ``cls(cls.Params(**params))``, errors in one line."""
    cls = get_class(name)
    try:
        validated = cls.Params(**dict(params or {}))
    except ValidationError as exc:
        raise PilotsimError(describe_validation_error(exc, f"forcing function {name!r}")) from None
    try:
        return cls(validated)
    except PilotsimError:
        raise
    except Exception as exc:  # a third-party constructor may fail in any way
        raise PilotsimError(f"forcing function {name!r} failed to start: {type(exc).__name__}: {exc}") from None
