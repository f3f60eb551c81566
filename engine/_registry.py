"""The controller registry: `[controller] method` → the class that builds the controller.

A method is a registered name (the built-ins "random-search", "best-of-batch" and "mpc",
or one added with `register_controller`), or a plug-in named ``"package.module:Class"``:
the module is imported from `sys.path` (`PYTHONPATH`) and its attribute must be a
subclass of `tvflow.engine.Controller` (checked by `make_controller`).

This module imports nothing of the engine at module level, so every other module may
import it (ControllerParams validates its method here). The built-ins are registered
as "module:Class" references and imported on first lookup, exactly as a plug-in is.
"""

from __future__ import annotations

import difflib
import importlib
from collections.abc import Callable

_BUILTINS = {
    "random-search": "tvflow.engine._controllers:RandomSearch",
    "best-of-batch": "tvflow.engine._controllers:BestOfBatch",
    "mpc": "tvflow.engine._mpc:ModelPredictive",
}
_REGISTRY: dict[str, str | Callable] = dict(_BUILTINS)


class ControllerLookupError(ValueError):
    """A `[controller] method` that names no controller (one line, naming the method)."""


def register_controller(name: str, factory: Callable | str) -> None:
    """Make `[controller] method = name` build controllers with `factory`.

    Args:
        name: the method name (no ":"; a built-in name cannot be replaced).
        factory: a `Controller` subclass, or a "package.module:Class" reference to one
            (imported on first use).
    """
    if not isinstance(name, str) or not name or ":" in name:
        raise ValueError(f"a controller name must be a non-empty string without ':', got {name!r}")
    if name in _BUILTINS:
        raise ValueError(f"controller {name!r} is built in and cannot be replaced")
    if not (callable(factory) or (isinstance(factory, str) and ":" in factory)):
        raise ValueError(f"controller {name!r}: the factory must be a class, got {factory!r}")
    _REGISTRY[name] = factory


def controller_names() -> list[str]:
    """The registered method names, built-ins first."""
    return [*_BUILTINS, *sorted(set(_REGISTRY) - set(_BUILTINS))]


def _load(reference: str, method: str):
    module_name, _, attr = reference.partition(":")
    if not module_name or not attr:
        raise ControllerLookupError(
            f"controller.method {method!r}: a plug-in is named 'package.module:Class'"
        )
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        raise ControllerLookupError(
            f"controller.method {method!r}: module {module_name!r} not found ({exc}); "
            "is its folder on PYTHONPATH?"
        ) from None
    obj = module
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ControllerLookupError(
                f"controller.method {method!r}: module {module_name!r} has no attribute {attr!r}"
            )
        obj = getattr(obj, part)
    return obj


def resolve_controller(method: str):
    """What `method` names (a registered name or "module:Class"), imported if need be;
    `tvflow.engine._controller.controller_class` checks that it is a `Controller`.

    Raises:
        ControllerLookupError: unknown name, module not found or attribute missing.
    """
    if not isinstance(method, str) or not method:
        raise ControllerLookupError(f"controller.method must be a string, got {method!r}")
    factory = _REGISTRY.get(method)
    if factory is None:
        if ":" not in method:
            near = difflib.get_close_matches(method, controller_names(), n=1)
            hint = f" (did you mean {near[0]!r}?)" if near else ""
            raise ControllerLookupError(
                f"controller.method {method!r} is not a controller{hint}; one of "
                f"{', '.join(repr(n) for n in controller_names())}, or a plug-in "
                "'package.module:Class'"
            )
        factory = method
    return _load(factory, method) if isinstance(factory, str) else factory
