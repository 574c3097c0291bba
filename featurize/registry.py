"""The modality registry: one :class:`Modality` object per feature cache, found by name.

A modality is everything about one kind of per-frame tensor: its settings class (the mapping
``featurize.<name>`` of ``params.yaml`` is built into it), its encoders (keyed by source and
name), the arrays of its cache, which other caches its featurize stage reads, and the training
inputs (processors) that read its cache. Each lives in one module, ``featurize.modalities.<name>``
(or any module that calls :func:`register`, e.g. a test), and registers itself when imported.

Names are known without importing those modules (:func:`modality_names` lists the package), and
an input's cache follows from its name (:func:`input_cache`: an input is a modality's name or
``<modality>_<head>``), so a stage imports the modules of exactly the modalities it touches:
``featurize@rgb`` only ``featurize.modalities.rgb``, ``train@V`` only those of V's inputs.

This module imports neither torch nor any modality module.
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

PACKAGE = "featurize.modalities"
"""The package whose modules are the built-in modalities (one module per modality name)."""


class UnknownModalityError(KeyError):
    """A modality or training input that no module registers."""

    def __str__(self) -> str:  # KeyError would print the message quoted
        return str(self.args[0])


@dataclass(eq=False)
class Modality:
    """One modality: settings, encoders, cache layout, the caches it reads, training inputs.

    A module makes one, registers it (:func:`register`) and fills it with the decorators
    :meth:`encoder` and :meth:`processor`."""

    name: str
    settings: type
    """Frozen dataclass of ``featurize.<name>`` (a ``featurize.config.ModalitySettings``)."""
    layout: tuple[str, ...] = ("features",)
    """Arrays of the cache, ``features`` first: every encoder declares exactly these outputs."""
    extra_keys: bool = False
    """Whether ``featurize.<name>`` may hold keys the settings class lacks (kept in its
    ``extra`` mapping, recorded in the cache's ``spec`` and so in its fingerprint)."""
    reads: Callable[[Any], tuple[str, ...]] = lambda spec: ()
    """The other modalities' caches the featurize stage reads under these (typed) settings."""
    files: Callable[[Any], tuple[str, ...]] = lambda spec: ()
    """Files the featurize stage reads under these (typed) settings besides the rollouts and
    caches: a perception checkpoint (a dep of the stage in dvc.yaml)."""
    resolve: Callable[[Any, Any], Any] | None = None
    """``(spec, featurize_config) -> spec``: settings as the encoder takes them, when they
    depend on another modality's (a region sensor pooling from the rgb cache)."""
    encoders: dict[tuple[str, str], type] = field(default_factory=dict)
    """(source, encoder name) -> Encoder class."""
    defaults: dict[str, str] = field(default_factory=dict)
    """source -> the encoder used when ``encoder`` is empty."""
    processors: dict[str, Callable] = field(default_factory=dict)
    """Training input name -> ``factory(shapes, dropout) -> nn.Module`` reading this cache."""
    module: str = ""
    """The module that registered it (set by :func:`register`)."""

    def encoder(self, source: str, name: str, default: bool = False) -> Callable:
        """Class decorator: register an Encoder subclass under (source, name)."""

        def wrap(cls):
            cls.modality, cls.source, cls.name = self.name, source, name
            self.encoders[(source, name)] = cls
            if default:
                self.defaults[source] = name
            return cls

        return wrap

    def processor(self, input_name: str) -> Callable:
        """Decorator: register a training input (processor factory) reading this cache. Its
        name is the modality's or ``<modality>_<head>``, so :func:`input_cache` finds it."""
        if input_name != self.name and not input_name.startswith(self.name + "_"):
            raise ValueError(
                f"input {input_name!r} of modality {self.name!r} must be named {self.name!r} "
                f"or {self.name + '_<head>'!r}"
            )

        def wrap(factory):
            self.processors[input_name] = factory
            return factory

        return wrap

    def encoder_name(self, spec) -> str:
        """The encoder ``spec`` asks for (its ``encoder``, else the source's default)."""
        name = spec.encoder or self.defaults.get(spec.source, "")
        if (spec.source, name) not in self.encoders:
            valid = sorted(n for s, n in self.encoders if s == spec.source)
            raise ValueError(
                f"featurize.{self.name}: no encoder {name!r} for source {spec.source!r}; "
                f"valid: {valid}"
            )
        return name

    def encoder_class(self, spec) -> type:
        return self.encoders[(spec.source, self.encoder_name(spec))]


_REGISTERED: dict[str, Modality] = {}
_RUNTIME: dict[str, str] = {}  # name -> module, for modalities registered outside PACKAGE


def register(modality: Modality, module: str | None = None) -> Modality:
    """Register ``modality`` (a modality module calls this at import time; a test may call it
    with its own module). ``module`` defaults to the caller's module."""
    import sys

    if module is None:
        module = sys._getframe(1).f_globals.get("__name__", "")
    modality.module = module
    if module != f"{PACKAGE}.{modality.name}":
        _RUNTIME[modality.name] = module
    _REGISTERED[modality.name] = modality
    return modality


def unregister(name: str) -> None:
    """Forget a modality registered at run time (tests)."""
    _RUNTIME.pop(name, None)
    if name not in _builtin_names():
        _REGISTERED.pop(name, None)


def _builtin_names() -> list[str]:
    package = importlib.import_module(PACKAGE)  # its __init__ imports no modality module
    return [m.name for m in pkgutil.iter_modules(package.__path__) if not m.name.startswith("_")]


def modality_names() -> tuple[str, ...]:
    """Every known modality (= cache) name: the modules of ``featurize.modalities`` and those
    registered at run time, none of them imported."""
    return tuple(dict.fromkeys([*_builtin_names(), *_RUNTIME]))


def _unknown(name: str, valid, what: str = "modality") -> UnknownModalityError:
    from pipeline.config import did_you_mean

    return UnknownModalityError(
        f"unknown {what} {name!r}{did_you_mean(name, valid)}; registered: {list(valid)}"
    )


def module_of(name: str) -> str:
    """The dotted module that registers modality ``name``."""
    if name in _RUNTIME:
        return _RUNTIME[name]
    if name in _builtin_names():
        return f"{PACKAGE}.{name}"
    raise _unknown(name, modality_names())


def load(name: str) -> Modality:
    """The registered Modality ``name`` (its module imported, if it was not yet)."""
    if name not in _REGISTERED:
        importlib.import_module(module_of(name))
    if name not in _REGISTERED:
        raise UnknownModalityError(f"{module_of(name)} registers no modality {name!r}")
    return _REGISTERED[name]


def cache_inputs(name: str, featurize_cfg) -> tuple[str, ...]:
    """The other modalities' caches the featurize stage of ``name`` reads under the resolved
    ``featurize_cfg`` (a ``featurize.config.FeaturizeConfig``): region with ``backbone:
    cache`` reads ``("rgb",)``; most read none."""
    return tuple(load(name).reads(featurize_cfg.settings(name)))


def input_cache(input_name: str) -> str:
    """The cache a training input reads, from its name alone (nothing imported): the modality
    it is named after, the longest one of which it is ``<modality>_<head>``. Whether that
    modality registers the input is :func:`has_input`'s question."""
    names = modality_names()
    if input_name in names:
        return input_name
    prefixes = [m for m in names if input_name.startswith(m + "_")]
    if not prefixes:
        raise _unknown(input_name, names, "training input (no modality of that name)")
    return max(prefixes, key=len)


def has_input(input_name: str) -> bool:
    """Whether some modality registers training input ``input_name`` (imports only its module)."""
    try:
        return input_name in load(input_cache(input_name)).processors
    except UnknownModalityError:
        return False


def processor(input_name: str) -> Callable:
    """The processor factory of training input ``input_name`` (imports only its modality)."""
    modality = load(input_cache(input_name))
    if input_name not in modality.processors:
        raise _unknown(input_name, input_names(), "training input")
    return modality.processors[input_name]


def input_names() -> tuple[str, ...]:
    """Every training input of every modality (this imports all modality modules)."""
    return tuple(i for m in modality_names() for i in load(m).processors)
