"""Emotion models by name: `@register("name")` for code in the tree or imported by a researcher, and
the entry-point group `earl.emotion_models` for models in their own installed package.

A researcher adds a model without touching this file, either

    from rig.emotion import register
    @register("mine")
    class MyModel: ...                      # reset(), step(transition) -> Emotion

or, from their own package's pyproject.toml,

    [project.entry-points."earl.emotion_models"]
    mine = "my_package.emotion:MyModel"

and then sets `emotion.model = "mine"` (parameters in `[emotion.params]`).
"""

from __future__ import annotations

import inspect
import logging
import re
from collections.abc import Callable, Mapping
from importlib.metadata import entry_points
from typing import Any

from rig.config import ConfigError
from rig.emotion.model import EmotionModel

log = logging.getLogger(__name__)

ENTRY_POINT_GROUP = "earl.emotion_models"
_NAME = re.compile(r"^[a-z][a-z0-9_-]*$")

ModelFactory = Callable[..., EmotionModel]
_registered: dict[str, ModelFactory] = {}


def register(name: str) -> Callable[[ModelFactory], ModelFactory]:
    """Class or function decorator: make `factory(**params)` available as model `name`."""
    if not _NAME.match(name):
        raise ValueError(f"emotion model name {name!r}: use lower-case letters, digits, '-' or '_'")

    def decorate(factory: ModelFactory) -> ModelFactory:
        existing = _registered.get(name)
        if existing is not None and _qualname(existing) != _qualname(factory):
            raise ValueError(f"emotion model {name!r} is already registered by {_qualname(existing)}")
        _registered[name] = factory
        return factory

    return decorate


def unregister(name: str) -> None:
    """Forget a registered model (a notebook redefining one; tests). Entry points are not affected."""
    _registered.pop(name, None)


def _qualname(obj: Any) -> str:
    return f"{getattr(obj, '__module__', '?')}.{getattr(obj, '__qualname__', repr(obj))}"


def _entry_points() -> dict[str, Any]:
    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def known_models() -> list[str]:
    """Every model name that `create_model` accepts now: registered ones and installed entry points."""
    return sorted(set(_registered) | set(_entry_points()))


def _factory(name: str) -> ModelFactory:
    if name in _registered:
        return _registered[name]
    ep = _entry_points().get(name)
    if ep is None:
        raise ConfigError(
            f"config key emotion.model: {name!r} is not a known emotion model; expected one of {known_models()}"
        )
    try:
        return ep.load()
    except Exception as e:  # a broken plug-in package: say which one, at start
        raise ConfigError(
            f"config key emotion.model: {name!r} comes from entry point {ep.value!r} "
            f"(group {ENTRY_POINT_GROUP}), which failed to load: {e!r}"
        ) from e


def model_parameters(name: str) -> dict[str, Any]:
    """The parameters model `name` accepts, with their defaults (for docs, `--help` and errors)."""
    factory = _factory(name)
    return {
        p.name: p.default
        for p in inspect.signature(factory).parameters.values()
        if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)
    }


def create_model(name: str, params: Mapping[str, Any] | None = None) -> EmotionModel:
    """Build model `name` with `params`; a bad name or parameter is a ConfigError naming the key."""
    factory = _factory(name)
    params = dict(params or {})
    allowed = model_parameters(name)
    for key, value in params.items():
        if key not in allowed:
            raise ConfigError(
                f"unknown config key emotion.params.{key} for emotion model {name!r}; allowed: {sorted(allowed)}"
            )
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"config key emotion.params.{key}: {value!r} has the wrong type; expected a number")
    model = factory(**params)
    if not isinstance(model, EmotionModel):
        raise ConfigError(
            f"config key emotion.model: {name!r} built {type(model).__name__}, which lacks reset() and step(transition)"
        )
    return model
