"""Typed configs and a CleanRL-style command line built from a dataclass.

Every agent script declares its settings as one dataclass; :func:`parse_config` turns the
fields into ``--kebab-case`` flags with their defaults and help texts, so
``python integrations/<agent>.py --help`` documents every flag.

Range checks live on the fields: ``flag(256, "minibatch size", low=1)``,
``flag(0.99, "discount factor", low=0.0, high=1.0)``, ``flag(3e-4, "learning rate",
low=0.0, low_exclusive=True)``; ``at_most="other_field"`` ties a field to another one
(``eta_min <= eta_max``), and ``unbounded="why"`` marks a numeric field that deliberately
accepts any finite value. Float fields refuse nan and inf whatever their bounds. The
checks run twice over the same declarations:

* on the command line, where the parser of :func:`build_parser` refuses an out-of-range
  value with argparse's usual error (exit status 2) naming the flag
  (``--batch-size must be >= 1, got 0``);
* in Python, where :func:`validate` raises ``ValueError`` (``TypeError`` for a value of the
  wrong type) naming the field; the agents' configs call it from
  ``RunConfig.__post_init__``, so ``SACConfig(batch_size=0)`` and
  ``dataclasses.replace(cfg, batch_size=0)`` are refused as the command line refuses them.

Example:
    >>> from dataclasses import dataclass
    >>> @dataclass
    ... class Demo:
    ...     batch_size: int = flag(256, "minibatch size", low=1)
    ...     gamma: float = flag(0.99, "discount factor", low=0.0, high=1.0)
    ...     def __post_init__(self) -> None:
    ...         validate(self)
    >>> Demo(batch_size=0)
    Traceback (most recent call last):
        ...
    ValueError: Demo: batch_size must be >= 1, got 0
    >>> Demo(gamma=float("nan"))
    Traceback (most recent call last):
        ...
    ValueError: Demo: gamma must be finite, got nan
    >>> parse_config(Demo, ["--gamma", "0.9"])
    Demo(batch_size=256, gamma=0.9)

**Presets.** A config class that mixes in :class:`Presets` and has a ``preset`` field
takes a named set of values at once (``--preset authors``, ``SACConfig(preset="authors")``):
its ``PRESETS`` table maps each preset name to ``{field: value}``. A value given explicitly
(a flag on the command line, a keyword in Python) wins over the preset's; a preset value
may be :class:`Derived` from the other resolved values (``update_after = batch_size``, an
episode limit that depends on the environment's suite). The resolved values are ordinary
field values: ``dataclasses.asdict`` (a run's ``config.json``) records every one of them
and the preset's name.

    >>> @dataclass
    ... class Net(Presets):
    ...     PRESETS = {"paper": {}, "big": {"hidden": 1024, "batch": Derived(lambda c: c.hidden // 2, "hidden / 2")}}
    ...     preset: str = flag("paper", "named defaults", choices=("paper", "big"))
    ...     hidden: int = flag(512, "units", low=1)
    ...     batch: int = flag(256, "batch", low=1)
    ...     def __post_init__(self) -> None:
    ...         apply_preset(self)
    ...         validate(self)
    >>> Net(preset="big"), Net(preset="big", hidden=64), parse_config(Net, ["--preset", "big", "--batch", "7"])
    (Net(preset='big', hidden=1024, batch=512), Net(preset='big', hidden=64, batch=32), Net(preset='big', hidden=1024, batch=7))
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import math
import numbers
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from typing import Any, ClassVar, TypeVar

__all__ = [
    "parse_config", "build_parser", "flag", "validate", "Bounds", "field_bounds", "numeric_fields",
    "Presets", "Derived", "apply_preset", "explicit_fields", "preset_values", "flags_table_markdown",
]

T = TypeVar("T")


def _fmt(x: Any) -> str:
    """A bound or value for a message: integers without a trailing ``.0``."""
    if isinstance(x, float) and math.isfinite(x) and x.is_integer() and abs(x) < 1e15:
        return str(int(x))
    return str(x)


@dataclasses.dataclass(frozen=True)
class Bounds:
    """The values a numeric config field accepts.

    Attributes:
        low, high: the bounds (None: none on that side); inclusive unless
            ``low_exclusive`` / ``high_exclusive``.
        at_most: the name of another field this one must not exceed.
        unbounded: why a numeric field has no bound (any finite value is accepted).
        reason: said after a violation (``updates_per_step must be 1 (no meaning offline)``).
    """

    low: float | None = None
    high: float | None = None
    low_exclusive: bool = False
    high_exclusive: bool = False
    at_most: str | None = None
    unbounded: str | None = None
    reason: str | None = None

    def __post_init__(self) -> None:
        if self.low_exclusive and self.low is None or self.high_exclusive and self.high is None:
            raise ValueError("an exclusive bound needs its value (low= / high=)")
        for name in ("low", "high"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, numbers.Real) or math.isnan(v)):
                raise ValueError(f"bound {name} must be a number, got {v!r}")
        if self.low is not None and self.high is not None and self.low > self.high:
            raise ValueError(f"empty range: low={self.low} > high={self.high}")
        if self.unbounded is not None and (self.low is not None or self.high is not None or self.at_most):
            raise ValueError("a field marked unbounded cannot also declare bounds")

    @property
    def bounded(self) -> bool:
        """Whether any bound (own or relative to another field) is declared."""
        return self.low is not None or self.high is not None or self.at_most is not None

    def describe(self) -> str:
        """The range in words: ``>= 1``, ``> 0``, ``in (0, 1]``, ``1`` (a single value).

        Example:
            >>> Bounds(0.0, 1.0, low_exclusive=True).describe(), Bounds(low=1).describe()
            ('in (0, 1]', '>= 1')
        """
        lo, hi = self.low, self.high
        if lo is not None and hi is not None:
            if lo == hi and not (self.low_exclusive or self.high_exclusive):
                return _fmt(lo)
            return f"in {'(' if self.low_exclusive else '['}{_fmt(lo)}, {_fmt(hi)}{')' if self.high_exclusive else ']'}"
        if lo is not None:
            return f"{'>' if self.low_exclusive else '>='} {_fmt(lo)}"
        if hi is not None:
            return f"{'<' if self.high_exclusive else '<='} {_fmt(hi)}"
        return "any finite value" if self.unbounded is not None else "any value"

    def contains(self, value: float) -> bool:
        """Whether ``value`` lies in ``[low, high]`` (open where exclusive)."""
        if self.low is not None and (value <= self.low if self.low_exclusive else value < self.low):
            return False
        if self.high is not None and (value >= self.high if self.high_exclusive else value > self.high):
            return False
        return True


def flag(
    default: Any,
    help: str,  # noqa: A002 - mirrors argparse
    *,
    low: float | None = None,
    high: float | None = None,
    low_exclusive: bool = False,
    high_exclusive: bool = False,
    at_most: str | None = None,
    unbounded: str | None = None,
    reason: str | None = None,
    choices: Sequence[Any] | None = None,
    words: Sequence[str] | None = None,
) -> Any:
    """A dataclass field with a help text for the command line and, for a numeric field,
    the range it accepts (see the module docstring and :class:`Bounds`).

    A special value (``threads 0 = torch's default``) belongs in ``help`` and inside the
    range. The default must lie in the range (checked here, when the class is defined).
    ``choices`` lists the only values accepted (``--algo``: an agent's table of variants):
    the command line offers exactly these and :func:`validate` refuses any other.
    ``words`` are strings a numeric field accepts besides its numbers (``--threads auto``;
    the field is annotated ``int | str``): the command line passes a word as it is and
    converts anything else to the number type, and the range applies to numbers only.

    Example:
        >>> from dataclasses import dataclass
        >>> @dataclass
        ... class Demo:
        ...     algo: str = flag("ace", "variant", choices=("ace", "sac"))
        ...     def __post_init__(self) -> None:
        ...         validate(self)
        >>> Demo(algo="td3")
        Traceback (most recent call last):
            ...
        ValueError: Demo: algo must be one of 'ace', 'sac', got 'td3'
    """
    metadata: dict[str, Any] = {"help": help}
    if words is not None:
        words = tuple(words)
        if not words or not all(isinstance(w, str) and w for w in words):
            raise ValueError(f"words must be non-empty strings, got {words!r}")
        if isinstance(default, str) and default not in words:
            raise ValueError(f"default {default!r} is not one of the words {words}")
        metadata["words"] = words
    if choices is not None:
        choices = tuple(choices)
        if not choices:
            raise ValueError("choices must not be empty")
        if default not in choices:
            raise ValueError(f"default {default!r} is not one of the choices {choices}")
        metadata["choices"] = choices
    if low is not None or high is not None or at_most is not None or unbounded is not None:
        bounds = Bounds(low, high, low_exclusive, high_exclusive, at_most, unbounded, reason)
        number = isinstance(default, numbers.Real) and not isinstance(default, bool)
        if number and not (math.isfinite(default) and bounds.contains(default)):
            raise ValueError(f"default {default!r} is outside its own range ({bounds.describe()})")
        metadata["bounds"] = bounds
    elif low_exclusive or high_exclusive:
        raise ValueError("an exclusive bound needs its value (low= / high=)")
    return dataclasses.field(default=default, metadata=metadata)


def _base_type(tp: Any) -> tuple[Any, bool]:
    """The scalar type of an annotation and whether None is allowed; ``int | str`` and
    ``float | str`` (a numeric field with ``words``) count as the number type."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0], len(args) < len(typing.get_args(tp))
        numbers_ = [a for a in args if a in (int, float)]
        if len(args) == 2 and str in args and len(numbers_) == 1:
            return numbers_[0], len(args) < len(typing.get_args(tp))
    return tp, False


@functools.cache
def _fields(cls: type) -> tuple[tuple[dataclasses.Field[Any], Any, bool], ...]:
    """``(field, scalar type, optional)`` of every field of the dataclass ``cls`` (cached:
    :func:`validate` runs at every construction)."""
    hints = typing.get_type_hints(cls)
    return tuple((f, *_base_type(hints[f.name])) for f in dataclasses.fields(cls))


def numeric_fields(cls: type) -> list[str]:
    """Names of the ``int`` and ``float`` fields (optional or not) of the dataclass ``cls``."""
    return [f.name for f, tp, _ in _fields(cls) if tp in (int, float)]


def field_bounds(cls: type, name: str) -> Bounds | None:
    """The :class:`Bounds` declared on field ``name`` of ``cls`` (None: none declared)."""
    for f, _, _ in _fields(cls):
        if f.name == name:
            return f.metadata.get("bounds")
    raise KeyError(f"{cls.__name__} has no field {name!r}")


def _problems(cls: type, values: Mapping[str, Any], name: Callable[[str], str]) -> list[tuple[type[Exception], str]]:
    """Every violated declaration of ``cls`` by ``values``, as ``(exception type, message)``;
    ``name`` spells a field in the messages (``batch_size`` or ``--batch-size``)."""
    out: list[tuple[type[Exception], str]] = []
    typed_ok: dict[str, bool] = {}
    specs = _fields(cls)
    for f, _, _ in specs:
        choices = f.metadata.get("choices")
        if choices is not None and f.name in values and values[f.name] not in choices:
            listed = ", ".join(repr(c) for c in choices)
            out.append((ValueError, f"{name(f.name)} must be one of {listed}, got {values[f.name]!r}"))
    for f, tp, _ in specs:
        if f.name in values and _is_str_tuple(tp):
            items = values[f.name]
            if isinstance(items, str) or not isinstance(items, (tuple, list)) or not all(isinstance(i, str) for i in items):
                out.append((TypeError, f"{name(f.name)} must be a sequence of strings, got {items!r}"))
    for f, tp, optional in specs:
        if f.name not in values or tp not in (int, float):
            continue
        value = values[f.name]
        if value is None and optional:
            typed_ok[f.name] = False  # nothing to compare with
            continue
        words: tuple[str, ...] = f.metadata.get("words", ())
        if words and isinstance(value, str):
            typed_ok[f.name] = False  # a word: no range
            if value not in words:
                out.append((ValueError, f"{name(f.name)} must be {_words_text(words)} or a number, got {value!r}"))
            continue
        # an int field with words takes an integral float too (``threads=0.0`` is 0 threads)
        kind = numbers.Integral if tp is int and not words else numbers.Real
        if isinstance(value, bool) or not isinstance(value, kind):
            out.append((TypeError, f"{name(f.name)} must be {'an int' if tp is int else 'a number'}, got {value!r}"))
            typed_ok[f.name] = False
            continue
        typed_ok[f.name] = True
        if (tp is float or kind is numbers.Real) and not math.isfinite(value):
            out.append((ValueError, f"{name(f.name)} must be finite, got {value}"))
            typed_ok[f.name] = False
            continue
        bounds: Bounds | None = f.metadata.get("bounds")
        if bounds is not None and not bounds.contains(typing.cast(float, value)):  # a Real, by the check above
            why = f" ({bounds.reason})" if bounds.reason else ""
            out.append((ValueError, f"{name(f.name)} must be {bounds.describe()}{why}, got {value}"))
        elif words and tp is int and not float(value).is_integer():
            out.append((ValueError, f"{name(f.name)} must be {_words_text(words)} or an integer, got {value}"))
    for f, _, _ in specs:
        bounds = f.metadata.get("bounds")
        other = bounds.at_most if bounds is not None else None
        if other is None or not typed_ok.get(f.name) or not typed_ok.get(other):
            continue
        if values[f.name] > values[other]:
            message = f"{name(f.name)} must be <= {name(other)} ({values[other]}), got {values[f.name]}"
            out.append((ValueError, message))
    return out


def _is_str_tuple(tp: Any) -> bool:
    """Whether an annotation is ``tuple[str, ...]`` (a flag taking one or more words)."""
    return typing.get_origin(tp) is tuple and typing.get_args(tp) == (str, Ellipsis)


def _words_text(words: Sequence[str]) -> str:
    """``'auto'``, ``'auto' or 'off'``: the words of a numeric field in a message."""
    quoted = [repr(w) for w in words]
    return quoted[0] if len(quoted) == 1 else ", ".join(quoted[:-1]) + " or " + quoted[-1]


def _cli_name(field_name: str) -> str:
    return "--" + field_name.replace("_", "-")


def validate(cfg: Any) -> None:
    """Check every numeric field of the dataclass instance ``cfg`` against its declared
    :class:`Bounds` (and finiteness for floats, and ``at_most`` between fields), and every
    field declared with ``choices`` against them.

    Raises:
        TypeError: a numeric field holds something else (a string, a bool).
        ValueError: a value is out of its range or not finite; the message names the
            field(s), e.g. ``SACConfig: batch_size must be >= 1, got 0``.
    """
    cls = type(cfg)
    values = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cls)}
    problems = _problems(cls, values, lambda n: n)
    if problems:
        kind = TypeError if any(k is TypeError for k, _ in problems) else ValueError
        raise kind(f"{cls.__name__}: " + "; ".join(msg for _, msg in problems))


class Derived:
    """A preset value computed from the config being resolved: ``Derived(fn, text)``
    gives ``fn(cfg)`` once every explicit and constant preset value is in place (derived
    values are computed in table order, each seeing the ones before). ``text`` says what
    it is in help texts and docs (``"--batch-size"``, ``"200 on metaworld/*, else 0"``).
    """

    def __init__(self, fn: Callable[[Any], Any], text: str) -> None:
        if not callable(fn):
            raise TypeError(f"Derived needs a callable, got {type(fn).__name__}")
        self.fn, self.text = fn, str(text)

    def __call__(self, cfg: Any) -> Any:
        return self.fn(cfg)

    def __repr__(self) -> str:
        return self.text


class Presets:
    """Mixin of a config dataclass with named presets (see the module docstring).

    ``PRESETS`` maps a preset name to ``{field: value or Derived}``; entries naming a field
    the class does not have are skipped (one table serves the agents that share most of
    their fields). The mixin records which fields a construction gave explicitly (keywords
    or positional arguments: :func:`explicit_fields`), so that :func:`apply_preset`, called
    by the class's ``__post_init__``, leaves them alone. ``dataclasses.replace`` passes every
    field, so a replaced config keeps its values (changing ``preset`` there re-applies
    nothing; build a new config instead).
    """

    PRESETS: ClassVar[Mapping[str, Mapping[str, Any]]] = {"paper": {}}

    def __new__(cls, *args: Any, **kwargs: Any) -> Any:
        self = super().__new__(cls)
        names: list[str] = [f.name for f in dataclasses.fields(cls) if f.init] if dataclasses.is_dataclass(cls) else []
        object.__setattr__(self, "_explicit_fields", frozenset(names[: len(args)]) | frozenset(kwargs))
        return self


def explicit_fields(cfg: Any) -> frozenset[str]:
    """The fields given explicitly when ``cfg`` was built (empty for a class without :class:`Presets`)."""
    return getattr(cfg, "_explicit_fields", frozenset())


def preset_values(cls: type, preset: str) -> dict[str, Any]:
    """``{field: value or Derived}`` of the preset ``preset`` of ``cls``, for the fields ``cls`` has.

    Raises:
        ValueError: ``cls`` has no such preset (the message lists those it has).
    """
    table: Mapping[str, Mapping[str, Any]] = getattr(cls, "PRESETS", {"paper": {}})
    if preset not in table:
        raise ValueError(f"{cls.__name__} has no preset {preset!r}; presets: {', '.join(table)}")
    names = {f.name for f in dataclasses.fields(cls)}
    return {k: v for k, v in table[preset].items() if k in names}


def apply_preset(cfg: Any) -> None:
    """Set the fields of the preset named ``cfg.preset`` that were not given explicitly:
    constants first, then :class:`Derived` values in table order. Call it from
    ``__post_init__`` before :func:`validate` (``RunConfig`` does).

    Raises:
        ValueError: the class has no preset of that name.
    """
    preset = getattr(cfg, "preset", "paper")
    values = preset_values(type(cfg), preset)
    given = explicit_fields(cfg)
    todo = {k: v for k, v in values.items() if k not in given}
    for name, value in todo.items():
        if not isinstance(value, Derived):
            setattr(cfg, name, value)
    for name, value in todo.items():
        if isinstance(value, Derived):
            setattr(cfg, name, value(cfg))


#: The default of every flag of :func:`parse_config`'s second parse: a value that is still
#: this object was not given on the command line.
_UNSET: Any = object()


class _ConfigParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` that, after parsing, range-checks the whole config (its
    declared :class:`Bounds`) and exits through :meth:`error` naming the flags."""

    def __init__(self, config_cls: type, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.config_cls = config_cls

    def parse_known_args(self, args: Sequence[str] | None = None, namespace: Any = None) -> Any:  # type: ignore[override]
        ns, extras = super().parse_known_args(args, namespace)
        values = {f.name: getattr(ns, f.name) for f in dataclasses.fields(self.config_cls)
                  if getattr(ns, f.name, _UNSET) is not _UNSET}
        problems = _problems(self.config_cls, values, _cli_name)
        if problems:
            self.error("; ".join(msg for _, msg in problems))
        return ns, extras


def _word_or_number(text: str, words: tuple[str, ...], number: type) -> Any:
    """A command-line value of a numeric field with ``words``: a word as it is, else the number.

    Raises:
        argparse.ArgumentTypeError: neither a word nor a number (argparse's usage error).
    """
    if text in words:
        return text
    try:
        return number(text)
    except ValueError:
        kind = "an integer" if number is int else "a number"
        raise argparse.ArgumentTypeError(f"must be {_words_text(words)} or {kind}, got {text!r}") from None


def _range_text(f: dataclasses.Field[Any]) -> str:
    """The declared range of a field in words (``>= 1``, ``in (0, 1], <= --hidden``,
    ``'auto' or >= 0``); empty when it declares none: the text ``--help`` puts after
    "must be" and the flags tables show."""
    bounds: Bounds | None = f.metadata.get("bounds")
    words = f.metadata.get("words")
    prefix = f"{_words_text(words)} or " if words else ""
    if bounds is None or not bounds.bounded:
        return prefix + "a number" if words else ""
    rng = bounds.describe() if bounds.low is not None or bounds.high is not None else ""
    if bounds.at_most:
        rng += (", " if rng else "") + f"<= {_cli_name(bounds.at_most)}"
    return prefix + rng


def _cell(text: str) -> str:
    """``text`` safe inside a Markdown table cell: one line, pipes escaped, ``<`` outside
    code spans written as an entity (a help text's ``<out>`` is not an HTML tag).

    Example:
        >>> print(_cell("resume from <out>/checkpoint.pt | `a<b`"))
        resume from &lt;out>/checkpoint.pt \\| `a<b`
    """
    parts = " ".join(str(text).split()).replace("|", "\\|").split("`")
    return "`".join(p if i % 2 else p.replace("<", "&lt;") for i, p in enumerate(parts))


def _value_text(value: Any) -> str:
    """A default or preset value as a flags table shows it, in code: ``on``/``off`` for
    booleans, numbers without a trailing ``.0``, a :class:`Derived` value by its text."""
    if isinstance(value, Derived):
        return value.text
    if isinstance(value, bool):
        return "`on`" if value else "`off`"
    if isinstance(value, float | int):
        return f"`{_fmt(value)}`"
    if value is None:
        return "`none`"
    if isinstance(value, tuple):
        return " ".join(f"`{v}`" for v in value) if value else "(none)"
    return f"`{value}`" if value != "" else "(empty)"


def flags_table_markdown(cls: type) -> str:
    """The flags of the config dataclass ``cls`` as a Markdown table: flag, default, range
    (as ``--help`` states it), the value of each preset other than the defaults' where it
    sets the field, and the help text. The site's agent pages show it (``docs/hooks.py``),
    so a flag added to a config class appears there with no page to edit.

    Example:
        >>> from dataclasses import dataclass
        >>> @dataclass
        ... class Demo(Presets):
        ...     PRESETS = {"paper": {}, "big": {"hidden": 1024}}
        ...     preset: str = flag("paper", "named defaults", choices=("paper", "big"))
        ...     hidden: int = flag(256, "units per layer", low=1)
        ...     sync: bool = flag(False, "fit in the foreground")
        >>> print(flags_table_markdown(Demo), end="")
        | flag | default | range | `--preset big` | what it does |
        |---|---|---|---|---|
        | `--preset` | `paper` | `paper`, `big` |  | named defaults |
        | `--hidden` | `256` | >= 1 | `1024` | units per layer |
        | `--[no-]sync` | `off` |  |  | fit in the foreground |
    """
    table: Mapping[str, Mapping[str, Any]] = getattr(cls, "PRESETS", {})
    presets = [name for name, values in table.items() if values]
    head = ["flag", "default", "range", *(f"`--preset {name}`" for name in presets), "what it does"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for f, tp, _ in _fields(cls):
        name = _cli_name(f.name)
        flag_text = f"`--[no-]{name[2:]}`" if tp is bool else f"`{name}`"
        default = f.default if f.default is not dataclasses.MISSING else typing.cast(Callable[[], Any], f.default_factory)()
        choices = f.metadata.get("choices")
        rng = ", ".join(f"`{c}`" for c in choices) if choices else _range_text(f)
        cells = [flag_text, _value_text(default), rng,
                 *(_value_text(table[p][f.name]) if f.name in table[p] else "" for p in presets),
                 f.metadata.get("help", "")]
        lines.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    return "\n".join(lines) + "\n"


def build_parser(cls: type, description: str | None = None) -> argparse.ArgumentParser:
    """An ``argparse`` parser with one flag per field of the dataclass ``cls``.

    A numeric flag's help ends with its range (``; must be >= 1``); parsing refuses values out of
    range with argparse's error (exit status 2) naming the flag.
    """
    parser = _ConfigParser(cls, description=description, formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    table: Mapping[str, Mapping[str, Any]] = getattr(cls, "PRESETS", {})
    for f, tp, optional in _fields(cls):
        name = _cli_name(f.name)
        # mypy does not narrow default_factory from the default's test (a field has one or the other)
        default = f.default if f.default is not dataclasses.MISSING else typing.cast(Callable[[], Any], f.default_factory)()
        help_text = f.metadata.get("help", "")
        rng = _range_text(f)
        if rng:
            help_text += f"; must be {rng}"
        for preset_name, values in table.items():
            if f.name in values:
                help_text += f"; --preset {preset_name}: {values[f.name]!r}"
        if tp is bool:
            parser.add_argument(name, action=argparse.BooleanOptionalAction, default=default, help=help_text)
            continue
        if _is_str_tuple(tp):  # --gym-packages a b: one or more words, a tuple in the config
            parser.add_argument(name, nargs="+", type=str, default=default, help=help_text, metavar=f.name.upper())
            continue
        choices = f.metadata.get("choices")
        if choices is None and typing.get_origin(tp) is typing.Literal:
            choices = typing.get_args(tp)
        conv = (type(choices[0]) if choices else tp)
        words = f.metadata.get("words")
        if words:
            conv = functools.partial(_word_or_number, words=tuple(words), number=tp)
        if optional:
            base = conv

            def conv(value: str, _base: Any = base) -> Any:
                return None if value.lower() == "none" else _base(value)

        parser.add_argument(name, type=conv, default=default, choices=choices, help=help_text, metavar=None if choices else f.name.upper())
    return parser


def parse_config(cls: type[T], argv: Sequence[str] | None = None, description: str | None = None) -> T:
    """Parse ``argv`` (default ``sys.argv[1:]``) into an instance of the dataclass ``cls``.

    Out-of-range values exit with status 2 and argparse's message naming the flag
    (``--batch-size must be >= 1, got 0``), before anything is built. Only the flags given
    on the command line are passed to ``cls``, so a ``--preset`` fills in the others (a
    flag given explicitly, even at its default value, wins over the preset); a config the
    preset makes inconsistent (``--preset authors --eta-max 0.05`` against its eta floor
    0.1) exits the same way, with the class's message.
    """
    parser = build_parser(cls, description)
    args = parser.parse_args(argv)
    detector = build_parser(cls, description)  # the same flags, with no defaults: what was given
    detector.set_defaults(**{f.name: _UNSET for f in dataclasses.fields(typing.cast(type, cls))})
    given = {k for k, v in vars(detector.parse_args(argv)).items() if v is not _UNSET}
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in vars(args).items() if k in given}
    try:
        return cls(**values)
    except (ValueError, TypeError) as err:
        parser.error(str(err))
        raise  # unreachable: error() exits
