"""The one config loader: TOML files to frozen dataclasses, and the shipped config files.

Dataset specs (:mod:`rsobench.dataset.spec`), baseline defaults (:func:`load_baseline`)
and training configs are TOML files read into frozen dataclasses with the same checks:
every value is checked against the field's type hint, unknown keys are rejected, and
every error is a :class:`~rsobench.errors.SpecError` naming the field, the value and
what is allowed.

Shipped files: the specs in ``datasets/`` and the baselines' defaults in ``baselines/``
at the top of the repository are the source of truth. A wheel carries copies under
``rsobench/_shipped/<kind>/`` (put there at build time by ``setup.py``), read with
:mod:`importlib.resources`; a checkout (an editable install) reads the top-level
folders themselves.
"""

from __future__ import annotations

import atexit
import contextlib
import dataclasses
import tomllib
import types
import typing
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from .errors import SpecError, require

SHIPPED_KINDS = ("datasets", "baselines")
SHIPPED_PACKAGE_DIR = "_shipped"
REPO_ROOT = Path(__file__).resolve().parents[1]
_MISSING = dataclasses.MISSING
_extracted = contextlib.ExitStack()
atexit.register(_extracted.close)


# -- TOML to dataclasses ---------------------------------------------------------------

def load_toml(path: str | Path, field: str, missing: str = "path of an existing TOML file") -> dict:
    """Parse a TOML file.

    Parameters
    ----------
    path : str or Path
        The file.
    field : str
        Field named in errors, e.g. ``"spec"`` or ``"--config"``.
    missing : str
        What is allowed, in words, when the file does not exist.

    Raises
    ------
    SpecError
        For a missing file or bad TOML.
    """
    path = Path(path)
    if not path.is_file():
        raise SpecError(field, str(path), missing)
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(field, str(path), f"valid TOML ({exc})") from None
    except UnicodeDecodeError as exc:
        raise SpecError(field, str(path), f"a UTF-8 TOML file ({exc})") from None


def dataclass_kwargs(cls, section: str, table: dict, only=None) -> dict:
    """Type-checked constructor arguments of dataclass ``cls`` from a TOML table.

    Parameters
    ----------
    cls : type
        A dataclass.
    section : str
        Dotted name of the table, prefixed to field names in errors; ``""`` for the
        top level of a file.
    table : dict
        The parsed table.
    only : sequence of str, optional
        The keys allowed (default: every field of ``cls``).

    Raises
    ------
    SpecError
        For an unknown key or a value of the wrong type.
    """
    hints = typing.get_type_hints(cls)
    names = list(only or (f.name for f in dataclasses.fields(cls)))
    allowed = (f"unknown key; allowed keys in [{section}]: {', '.join(names)}" if section
               else f"unknown key; allowed top-level keys: {', '.join(names)}")
    kwargs = {}
    for key, value in table.items():
        field_name = f"{section}.{key}" if section else key
        require(key in names, field_name, value, allowed)
        kwargs[key] = coerce(field_name, value, hints[key])
    return kwargs


def build_dataclass(cls, section: str, table: dict, only=None, **given):
    """An instance of dataclass ``cls`` from a TOML table (see :func:`dataclass_kwargs`).

    Fields in ``given`` are passed as they are; a field without a default that is neither
    in ``table`` nor in ``given`` is an error.

    Raises
    ------
    SpecError
        For an unknown key, a value of the wrong type or a missing required key.
    """
    require(isinstance(table, dict), section or "config", table, "a TOML table")
    kwargs = {**dataclass_kwargs(cls, section, table, only=only), **given}
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if (f.init and f.name not in kwargs and f.default is _MISSING and f.default_factory is _MISSING):
            raise SpecError(f"{section}.{f.name}" if section else f.name, None,
                            f"required ({_hint_name(hints[f.name])})")
    return cls(**kwargs)


def coerce(field: str, value, hint):
    """Check ``value`` against a type hint and return it in that type.

    Supported: ``str``, ``int``, ``float`` (integers are accepted), ``bool``, ``dict``
    (a TOML table), ``tuple[T, ...]`` and ``tuple[T, T]`` (from TOML lists) and
    optionals (``T | None``, checked as ``T``).

    Raises
    ------
    SpecError
        When ``value`` does not fit ``hint``.
    """
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in args if a is not type(None)]
        return coerce(field, value, inner[0])
    if origin is tuple:
        kind = args[0]
        if args[-1] is Ellipsis:
            require(isinstance(value, list) and len(value) > 0, field, value,
                    f"a non-empty list of {kind.__name__} values")
        else:
            require(isinstance(value, list) and len(value) == len(args), field, value,
                    f"a list of {len(args)} {kind.__name__} values")
        return tuple(coerce(f"{field}[{i}]", v, kind) for i, v in enumerate(value))
    if hint is dict or origin is dict:
        require(isinstance(value, dict), field, value, "a TOML table")
        return dict(value)
    if hint is bool:
        require(isinstance(value, bool), field, value, "true or false")
        return value
    if hint is float:
        require(isinstance(value, (int, float)) and not isinstance(value, bool), field, value, "a number")
        return float(value)
    if hint is int:
        require(isinstance(value, int) and not isinstance(value, bool), field, value, "an integer")
        return value
    if hint is str:
        require(isinstance(value, str), field, value, "a string")
        return value
    raise TypeError(f"unsupported type hint {hint!r} for {field}")


def _hint_name(hint) -> str:
    return getattr(hint, "__name__", str(hint))


# -- shipped files ---------------------------------------------------------------------

def shipped_dir(kind: str):
    """The folder of shipped ``kind`` files (``"datasets"`` or ``"baselines"``).

    The package's copy (``rsobench/_shipped/<kind>``, in a wheel) when there is one,
    else the checkout's top-level ``<kind>/`` folder. Returns a
    :class:`importlib.resources.abc.Traversable` (a :class:`~pathlib.Path` unless the
    package is imported from a zip file).
    """
    require(kind in SHIPPED_KINDS, "kind", kind, f"one of {', '.join(SHIPPED_KINDS)}")
    packaged = resources.files(__package__) / SHIPPED_PACKAGE_DIR / kind
    if packaged.is_dir():
        return packaged
    return REPO_ROOT / kind


def shipped_names(kind: str) -> list[str]:
    """Sorted names (file stems) of the shipped ``kind`` files; empty if there are none."""
    folder = shipped_dir(kind)
    if not folder.is_dir():
        return []
    return sorted(p.name.removesuffix(".toml") for p in folder.iterdir()
                  if p.name.endswith(".toml") and p.is_file())


def shipped_file(kind: str, name: str) -> Path:
    """Path of the shipped file ``<kind>/<name>.toml``.

    Raises
    ------
    SpecError
        When no such file is shipped; the error lists the names that are.
    """
    names = shipped_names(kind)
    require(name in names, kind.removesuffix("s"), name,
            f"a shipped name ({', '.join(names) or 'none found'})")
    resource = shipped_dir(kind) / f"{name}.toml"
    if isinstance(resource, Path):
        return resource
    return _extracted.enter_context(resources.as_file(resource))


# -- baselines -------------------------------------------------------------------------

@dataclass(frozen=True)
class BaselineConfig:
    """A baseline's defaults: ``baselines/<name>.toml``.

    Parameters
    ----------
    method : str
        The method name the defaults belong to.
    description : str
        One line about the method.
    params : dict
        Default constructor parameters (the ``[params]`` table).
    presets : dict
        Learned methods: named sets of architecture and training settings
        (``[presets.<name>]``), chosen by the ``preset`` parameter.
    train : dict
        Learned methods: the training recipe shared by the presets (``[train]``).
    """

    method: str
    description: str = ""
    params: dict = field(default_factory=dict)
    presets: dict = field(default_factory=dict)
    train: dict = field(default_factory=dict)


def load_baseline(name_or_path: str | Path) -> BaselineConfig:
    """Load a baseline's defaults by shipped name (``"gk-tikhonov"``) or TOML file path.

    A string ending in ``.toml`` or holding a path separator is a path.

    Raises
    ------
    SpecError
        For an unknown name, a missing file, bad TOML, an unknown key or a wrong type.
    """
    text = str(name_or_path)
    if isinstance(name_or_path, Path) or text.endswith(".toml") or "/" in text or "\\" in text:
        path = Path(name_or_path)
    else:
        names = shipped_names("baselines")
        require(text in names, "baseline", text,
                f"a TOML file or a shipped baseline name ({', '.join(names) or 'none found'})")
        path = shipped_file("baselines", text)
    data = load_toml(path, "baseline", "path of an existing baseline TOML file (see baselines/)")
    return build_dataclass(BaselineConfig, "", data)
