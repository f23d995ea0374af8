"""Where the batch engine finds its stages and generators, and what options each takes.

Stages
    fabkit's own are listed in :data:`STAGES` ("module:function", loaded when
    used); other packages add theirs through the entry point group
    ``fabkit.batch_stages``: each entry point is a callable returning a mapping
    ``{name: stage}`` (``scans`` adds ``simulate`` and ``analyze`` this way, so
    ``fabkit`` never imports ``scans``). A stage's options are its keyword-only
    parameters; a stage that takes ``**options`` lists them with an attribute
    ``batch_options``, a callable returning ``{name: type}``.
Generators
    the table of ``fabkit generate`` (:data:`fabkit.cli.generate.GENERATORS`)
    with the options of its argument parser: a generator takes the options of
    the argument groups whose title names it (``knet``: the groups "grid (knet,
    pipe, developable)" and "knet"), or all of them when no title names it.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import logging
import re
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import cache
from importlib.metadata import entry_points
from typing import Any

from .errors import BatchError

#: fabkit's own stages, name -> "module:function"; a new stage is one line here.
STAGES: dict[str, str] = {
    "design": "fabkit.batch.stages:design",
    "offset": "fabkit.batch.stages:offset",
    "perturb": "fabkit.batch.stages:perturb",
    "solve": "fabkit.batch.stages:solve",
    "check": "fabkit.batch.stages:check",
    "strips": "fabkit.batch.stages:strips",
    "panels": "fabkit.batch.stages:panels",
    "deploy": "fabkit.batch.stages:deploy",
}

#: the entry point group through which other packages add stages
GROUP = "fabkit.batch_stages"

#: names a stage cannot take: the design's parameters and output (``mesh.*``, mesh.cmesh.json)
RESERVED = ("mesh", "task")

Stage = Callable[..., Mapping[str, Any] | None]

_MISSING = inspect.Parameter.empty

#: entry points whose stages failed to load, name -> why (named in "unknown stage" errors)
_BROKEN: dict[str, str] = {}

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Option:
    """One option of a stage or a generator: its type (a hint), default and whether it is needed."""

    name: str
    hint: Any = Any
    default: Any = None
    required: bool = False
    choices: tuple[Any, ...] | None = None


@dataclass(frozen=True)
class StageInfo:
    """A registered stage: its callable, where it comes from and its options (None: any).

    A stage that makes the task's design (``func.batch_source = True``, as
    ``design``) may start a sweep that has no ``mesh``.
    """

    name: str
    func: Stage
    provider: str
    options: dict[str, Option] | None

    @property
    def source(self) -> bool:
        return bool(getattr(self.func, "batch_source", False))

    @property
    def summary(self) -> str:
        """The first line of the stage's docstring."""
        doc = inspect.getdoc(self.func) or ""
        return doc.splitlines()[0] if doc else ""


def load_ref(ref: str) -> Any:
    """The object of a ``"module:attribute"`` reference."""
    mod, sep, attr = ref.partition(":")
    if not sep or not mod or not attr:
        raise BatchError(f"a stage reference is 'module:function', got {ref!r}")
    try:
        return getattr(importlib.import_module(mod), attr)
    except (ImportError, AttributeError) as exc:
        raise BatchError(f"cannot load the stage {ref!r}: {exc}") from None


def stage_options(func: Stage) -> dict[str, Option] | None:
    """The options ``func`` takes (its keyword-only parameters, or ``func.batch_options()``)."""
    try:
        hints = typing.get_type_hints(func)
    except (NameError, TypeError):
        hints = {}
    found: dict[str, Option] = {}
    open_ended = False
    params = list(inspect.signature(func).parameters.values())[1:]  # the first is ctx
    for p in params:
        if p.kind is p.VAR_KEYWORD:
            open_ended = True
        elif p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD):
            found[p.name] = Option(
                p.name,
                hints.get(p.name, Any),
                None if p.default is _MISSING else p.default,
                p.default is _MISSING,
            )
    if open_ended:
        extra = getattr(func, "batch_options", None)
        if extra is None:
            return None
        for name, hint in extra().items():
            found[name] = Option(name, hint)
    return found


@cache
def registry() -> dict[str, StageInfo]:
    """Every stage: fabkit's, then those of the entry point group ``fabkit.batch_stages``."""
    found: dict[str, StageInfo] = {}
    for name, ref in STAGES.items():
        func = load_ref(ref)
        found[name] = StageInfo(name, func, "fabkit", stage_options(func))
    for ep in sorted(entry_points(group=GROUP), key=lambda e: e.name):
        try:
            provided = ep.load()
            mapping = provided() if callable(provided) else provided
        except Exception as exc:  # a broken plug-in must not take fabkit's own stages down
            _BROKEN[ep.name] = f"{type(exc).__name__}: {exc}"
            log.warning("the batch stages of %r (%s) did not load: %s", ep.name, ep.value, exc)
            continue
        for name, func in dict(mapping).items():
            if name in found or name in RESERVED:
                raise BatchError(
                    f"entry point {ep.name!r} ({GROUP}) adds the stage {name!r}, which is taken"
                )
            found[name] = StageInfo(name, func, ep.name, stage_options(func))
    return found


def get_stage(name: str) -> StageInfo:
    """The stage called ``name`` (a registered name or a ``module:function`` reference)."""
    reg = registry()
    if name in reg:
        return reg[name]
    if ":" in name:
        func = load_ref(name)
        return StageInfo(name, func, "reference", stage_options(func))
    broken = "".join(f"; the stages of {k!r} did not load ({v})" for k, v in _BROKEN.items())
    raise BatchError(f"unknown stage {name!r}; stages: {', '.join(sorted(reg))}{broken}")


# ------------------------------------------------------------------ generators
def _groups_of(title: str | None) -> set[str]:
    return set(re.findall(r"[A-Za-z][\w-]*", title or ""))


@cache
def _generate_parser() -> argparse.ArgumentParser:
    from ..cli import generate

    root = argparse.ArgumentParser(add_help=False)
    sub = root.add_subparsers()
    generate.register(sub)
    parser: argparse.ArgumentParser = sub.choices["generate"]
    return parser


def generators() -> dict[str, str]:
    """Generator name -> its one-line description (the table of ``fabkit generate``)."""
    from ..cli.generate import GENERATORS

    return {name: help_ for name, (help_, _) in GENERATORS.items()}


#: options of the generate command that are not a generator's parameters
_NOT_PARAMETERS = {"help", "output", "quiet", "name"}


def generator_options(name: str) -> dict[str, Option]:
    """The options generator ``name`` takes (argparse dest -> :class:`Option`).

    The options of the argument groups whose title names the generator, or, for
    a generator no title names, of every group that names some generator; never
    the positional arguments, nor groups that name no generator.
    """
    from ..cli.generate import GENERATORS

    if name not in GENERATORS:
        raise BatchError(f"unknown generator {name!r}; generators: {', '.join(GENERATORS)}")
    parser = _generate_parser()
    names = set(GENERATORS)
    groups = parser._action_groups  # argparse keeps the group of each option only here
    plain = parser._optionals  # the untitled group: options of every generator
    mentioned = any(name in _groups_of(g.title) for g in groups if g is not plain)
    found: dict[str, Option] = {}
    for g in groups:
        tokens = _groups_of(g.title) & names
        if g is not plain and (not tokens or (mentioned and name not in tokens)):
            continue
        for act in g._group_actions:
            if not act.option_strings or act.dest in _NOT_PARAMETERS:
                continue
            hint = act.type if isinstance(act.type, type) else str
            choices = tuple(act.choices) if act.choices is not None else None
            found[act.dest] = Option(act.dest, hint, act.default, False, choices)
    return found


_UNIT_IN_HELP = re.compile(r"\((mm|deg|rad|%)\)")


def generator_unit(name: str, option: str) -> str | None:
    """The unit ``fabkit generate``'s help gives option ``option`` (``"mm"``, ``"deg"``,
    ``"rad"``), or None; ``name`` is the generator (its options are shared)."""
    for act in _generate_parser()._actions:
        if act.dest == option and act.help:
            m = _UNIT_IN_HELP.search(act.help)
            return m.group(1) if m else None
    return None


def stage_unit(name: str, option: str) -> str | None:
    """The unit of option ``option`` of stage ``name`` (its ``batch_units``), or None."""
    try:
        func = get_stage(name).func
    except BatchError:
        return None
    units: dict[str, str] = getattr(func, "batch_units", {})
    return units.get(option)


def generator(name: str) -> Callable[[argparse.Namespace], Any]:
    """The builder of generator ``name`` (it takes the namespace of ``fabkit generate``)."""
    from ..cli.generate import GENERATORS

    if name not in GENERATORS:
        raise BatchError(f"unknown generator {name!r}; generators: {', '.join(GENERATORS)}")
    return GENERATORS[name][1]


class RecordingNamespace(argparse.Namespace):
    """A namespace that notes which options a generator read (``read``)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        object.__setattr__(self, "read", set())

    def __getattribute__(self, key: str) -> Any:
        if not key.startswith("_") and key != "read":
            object.__getattribute__(self, "read").add(key)
        return object.__getattribute__(self, key)


def generator_namespace(name: str, options: Mapping[str, Any]) -> RecordingNamespace:
    """The namespace ``fabkit generate NAME`` would parse, with ``options`` set."""
    ns = RecordingNamespace(name=name, output=None, quiet=True)
    for act in _generate_parser()._actions:
        if act.dest not in _NOT_PARAMETERS and act.dest != argparse.SUPPRESS:
            setattr(ns, act.dest, act.default)
    for key, value in options.items():
        setattr(ns, key, value)
    ns.read.clear()
    return ns


def build_design(name: str, options: Mapping[str, Any]) -> Any:
    """Run generator ``name`` with ``options``; :class:`BatchError` for an option it ignored.

    The argument groups tell most generators' options apart; a generator that no
    group names (``demo``) is caught here, when it has run without reading one.
    """
    ns = generator_namespace(name, options)
    mesh = generator(name)(ns)
    unused = sorted(set(options) - ns.read)
    if unused:
        raise BatchError(
            f"generator {name!r} has no parameter {', '.join(map(repr, unused))} (it did not "
            "use it)"
        )
    return mesh


# ------------------------------------------------------------------ values
def _describe(hint: Any) -> str:
    if hint is bool:
        return "true or false"
    if hint is int:
        return "an integer"
    if hint is float:
        return "a number"
    if hint is str:
        return "a string"
    origin = typing.get_origin(hint)
    if origin in (list, tuple):
        return "a list"
    if origin is typing.Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(hint))
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_describe(a) for a in typing.get_args(hint) if a is not type(None))
    return str(hint)


def value_error(value: Any, option: Option) -> str | None:
    """Why ``value`` does not fit ``option``, or None when it does."""
    if option.choices is not None and value not in option.choices:
        return f"expected one of {', '.join(map(str, option.choices))}, got {value!r}"
    if _fits(value, option.hint) or (value is None and not option.required):
        return None
    return f"expected {_describe(option.hint)}, got {value!r}"


def _fits(value: Any, hint: Any) -> bool:  # noqa: PLR0911 - one return per kind of type
    if hint is Any or hint is inspect.Parameter.empty:
        return True
    if hint is type(None):
        return value is None
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint is str:
        return isinstance(value, str)
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        return any(_fits(value, a) for a in typing.get_args(hint))
    if origin is typing.Literal:
        return value in typing.get_args(hint)
    if origin in (list, tuple):
        args = [a for a in typing.get_args(hint) if a is not Ellipsis]
        return isinstance(value, list) and all(_fits(v, args[0] if args else Any) for v in value)
    return True


def convert(value: Any, option: Option) -> Any:
    """``value`` in the option's own type (an int for a float option becomes a float)."""
    if option.hint is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value
