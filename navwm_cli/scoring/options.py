"""Typed options for scorers and episode terms, as simonw/llm gives each model an ``Options`` class.

A scorer (or term) declares its options as a nested dataclass::

    class LatentL2Scorer(GoalScorer):
        @dataclass(frozen=True)
        class Options(ScorerOptions):
            pool: int = option(1, "average-pool the latent maps pool x pool before comparing", min=1)
            frames: str = option("last", "which imagined frames count", choices=("last", "mean", "min"))

Each field has a type (``bool``, ``int``, ``float``, ``str``, or one of them ``| None``), a default,
one line of help, and optionally a range (``min``/``max`` inclusive, ``above`` exclusive) or
``choices``. Building an ``Options`` checks every value and raises :class:`ScorerError` naming the
owner (``scorer 'latent-l2'``), the option, the value and what is allowed. ``navwm plugins``
prints the fields (:func:`describe`); the command line's ``ID:key=value`` strings become values
through :meth:`ScorerOptions.parse` (called only by :mod:`navwm_cli.scoring.spec`).

Constructor arguments that are objects, not settings (a codec instance, a depth provider, a
loaded network), stay keyword arguments of the scorer and are not options.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import os
import typing
from dataclasses import dataclass
from typing import Any, ClassVar

from navwm_cli.scoring.base import ScorerError

_BOOLS = {"true": True, "false": False, "1": True, "0": False, "yes": True, "no": False, "on": True, "off": False}
_NONES = ("none", "null")


def option(default: Any, help: str, *, min: float | None = None, max: float | None = None,
           above: float | None = None, choices: tuple[str, ...] | None = None) -> Any:
    """A dataclass field with help text and an allowed range or set of choices."""
    return dataclasses.field(default=default, metadata={"help": help, "min": min, "max": max, "above": above,
                                                         "choices": choices})


@dataclass(frozen=True)
class OptionInfo:
    """One option as ``navwm plugins`` shows it."""

    name: str
    type: str  # "int", "float", "bool", "str", with " | None" when None is allowed
    default: Any
    help: str
    allowed: str  # e.g. "an integer >= 1", "one of last, mean, min"


@dataclass(frozen=True)
class ScorerOptions:
    """Base of every ``Options`` dataclass; ``owner`` ("scorer 'latent-l2'") is set by the class that nests it."""

    owner: ClassVar[str] = "scorer"

    def __post_init__(self) -> None:
        for f, (kind, nullable) in _field_types(type(self)).items():
            value = _check(self.owner, f, kind, nullable, getattr(self, f.name))
            object.__setattr__(self, f.name, value)

    @classmethod
    def make(cls, **values: Any) -> ScorerOptions:
        """Options from Python values; an unknown name is an error listing the valid ones."""
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = [k for k in values if k not in names]
        if unknown:
            given = ", ".join(f"{k}={values[k]!r}" for k in unknown)
            raise ScorerError(f"{cls.owner}: unknown option {given}; its options are: {', '.join(names) or 'none'}")
        return cls(**values)

    @classmethod
    def parse(cls, raw: dict[str, Any]) -> ScorerOptions:
        """Options from the command line's ``key=value`` pairs: a string is parsed as its field's type
        (``"8"`` -> 8, ``"true"`` -> True, ``"none"`` -> None), any other value is taken as it is."""
        fields = {f.name: (f, t) for f, t in _field_types(cls).items()}
        values = {}
        for key, value in raw.items():
            if key not in fields:
                raise ScorerError(f"{cls.owner}: unknown option {key}={format_value(value)}; its options are: "
                                  f"{', '.join(fields) or 'none'}")
            f, (kind, nullable) = fields[key]
            if isinstance(value, str):
                try:
                    values[key] = _check(cls.owner, f, kind, nullable, _parse(cls.owner, f, kind, nullable, value))
                except ScorerError:
                    raise _bad(cls.owner, f, kind, nullable, value) from None  # the value as it was typed
            else:
                values[key] = value
        return cls(**values)

    def values(self) -> dict[str, Any]:
        """The options as constructor keyword arguments."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    def changed(self) -> dict[str, Any]:
        """The options that differ from their defaults (for a short spec string)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if getattr(self, f.name) != f.default}


def describe(options: type[ScorerOptions]) -> list[OptionInfo]:
    """Every field of ``options``: name, type, default, help and what is allowed."""
    out = []
    for f, (kind, nullable) in _field_types(options).items():
        type_name = kind.__name__ + (" | None" if nullable else "")
        out.append(OptionInfo(f.name, type_name, f.default, f.metadata.get("help", ""), _allowed(f, kind, nullable)))
    return out


def format_value(value: Any) -> str:
    """A value as the command line writes it (``true``, ``none``, ``0.4``)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    return "none" if value is None else str(value)


# ---------------------------------------------------------------------------------------------


def _field_types(cls: type) -> dict[dataclasses.Field, tuple[type, bool]]:
    hints = typing.get_type_hints(cls)
    out = {}
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        nullable = type(None) in typing.get_args(hint)
        kind = args[0] if nullable and len(args) == 1 else hint
        if kind not in (bool, int, float, str):
            raise TypeError(f"{cls.__qualname__}.{f.name}: option types are bool, int, float or str (or | None), "
                            f"got {hint!r}")
        out[f] = (kind, nullable)
    return out


def _allowed(f: dataclasses.Field, kind: type, nullable: bool) -> str:
    meta = f.metadata
    if meta.get("choices"):
        text = "one of " + ", ".join(meta["choices"])
    elif kind is bool:
        text = "true or false"
    elif kind is str:
        text = "a string"
    else:
        text = "an integer" if kind is int else "a number"
        lo, hi, above = meta.get("min"), meta.get("max"), meta.get("above")
        if above is not None and hi is not None:
            text += f" in ({above}, {hi}]"
        elif lo is not None and hi is not None:
            text += f" in [{lo}, {hi}]"
        elif above is not None:
            text += f" > {above}"
        elif lo is not None:
            text += f" >= {lo}"
        elif hi is not None:
            text += f" <= {hi}"
    return text + (", or none" if nullable else "")


def _bad(owner: str, f: dataclasses.Field, kind: type, nullable: bool, value: Any) -> ScorerError:
    shown = value if isinstance(value, str) else format_value(value) if isinstance(value, bool | numbers.Real | None) else repr(value)
    return ScorerError(f"{owner}: option {f.name}={shown} is not valid: expected {_allowed(f, kind, nullable)}")


def _check(owner: str, f: dataclasses.Field, kind: type, nullable: bool, value: Any) -> Any:
    """``value`` as the field's type (an int where a float is wanted becomes a float), or ScorerError."""
    if value is None:
        if nullable:
            return None
        raise _bad(owner, f, kind, nullable, value)
    meta = f.metadata
    if kind is bool:
        if not isinstance(value, bool):
            raise _bad(owner, f, kind, nullable, value)
        return value
    if kind is str:
        if isinstance(value, os.PathLike):
            value = os.fspath(value)
        if not isinstance(value, str) or (meta.get("choices") and value not in meta["choices"]):
            raise _bad(owner, f, kind, nullable, value)
        return value
    if isinstance(value, bool) or not isinstance(value, numbers.Integral if kind is int else numbers.Real):
        raise _bad(owner, f, kind, nullable, value)
    number = int(value) if kind is int else float(value)
    lo, hi, above = meta.get("min"), meta.get("max"), meta.get("above")
    if (not math.isfinite(number) or (lo is not None and number < lo) or (hi is not None and number > hi)
            or (above is not None and number <= above)):
        raise _bad(owner, f, kind, nullable, value)
    return number


def _parse(owner: str, f: dataclasses.Field, kind: type, nullable: bool, text: str) -> Any:
    """A command-line string as the field's type (then checked by the dataclass)."""
    word = text.strip()
    if nullable and word.lower() in _NONES:
        return None
    if kind is str:
        return text
    if kind is bool:
        if word.lower() in _BOOLS:
            return _BOOLS[word.lower()]
        raise _bad(owner, f, kind, nullable, text)
    try:
        return int(word) if kind is int else float(word)
    except ValueError:
        raise _bad(owner, f, kind, nullable, text) from None
