"""Run configurations: command-line flags generated from frozen dataclasses, config files, the resolved config.

A command describes its configuration as `Part`s: a frozen dataclass instance whose field values are the
defaults, under a key ("" for the top level; "planner" gives `--planner.samples` and a `[planner]` table).
`add_arguments` generates one flag per field (nested dataclasses recurse with dotted names, e.g.
`--world.friction`) plus `--config FILE`; `resolve_args` merges

    dataclass defaults  <  the --config file (TOML; YAML if PyYAML is importable; JSON)  <  explicit flags

into `args.config_values` ({dotted path: value}) and sets each top-level field as an attribute of `args`;
`build` makes a part's dataclass from a base instance and those values (the dataclass validates them);
`write_config` writes the resolved configuration as TOML, which `--config` reads back, so that
`fmplan CMD --config that-file` repeats the run.

Values on the command line: numbers and strings as usual; booleans `--flag` / `--no-flag`; `none` for an
optional field's None; tuples of numbers comma-separated (`--emdn.hidden 64,64`); tuples of strings or
regions by repeating the flag (`--lesions circle:5,5,1.5 --lesions rect:0,0,1,1`; `none` alone: empty).
In files the keys are the dataclass field names; TOML has no null, so None is written as "none".

Paths: a field whose metadata says `{"path": True}` (`fmplan train --data`, `fmplan heatmap --model`) holds a
file name. On the command line it is relative to the working directory; in a config file, to the folder of
that file, so that a written config replays from anywhere (`write_config` stores such a path relative to
the config's folder, or absolute where no relative path leads there, e.g. another drive).

Why not tyro or jsonargparse: both would replace the argparse registry of `train.cli` (and its lazy
imports) for their own parser, bring 3-4 dependencies, and tyro reads no config files; what fmplan needs
(flat and dotted flags, defaults in `--help`, a strict file format with unknown keys refused) is this module.
"""

from __future__ import annotations

import argparse
import dataclasses
import difflib
import json
import math
import os
import re
import struct
import tomllib
import types
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from dynamics._version import __version__
from dynamics.checks import INT32_MAX, SEED_MAX, check_seed
from train.io.data import CONFIG_META_KEY as META_KEY
from train.io.data import atomic_write_text, check_input_file

DEST_PREFIX = "cfg:"
_NONE_WORDS = ("none", "null")
_CLEAR = object()  # `--list-flag none`: the empty tuple


@dataclass(frozen=True)
class Part:
    """One dataclass of a command's configuration.

    key: its table in a config file and the prefix of its flags ("": the top level, flags `--field`);
    default: the dataclass instance whose values are the defaults shown in `--help`; skip: fields not exposed;
    title: the `--help` group title.
    """

    key: str
    default: Any
    skip: tuple[str, ...] = ()
    title: str | None = None

    def __post_init__(self):
        if not (dataclasses.is_dataclass(self.default) and not isinstance(self.default, type)):
            raise ValueError(f"Part {self.key!r}: default must be a dataclass instance, got {self.default!r}")


@dataclass(frozen=True)
class _Codec:
    """Text and file forms of a non-dataclass leaf type (a region of the push world)."""

    parse: Callable[[str], Any]
    load: Callable[[Any], Any]
    dump: Callable[[Any], Any]
    metavar: str


@dataclass(frozen=True)
class _Leaf:
    path: str
    parse: Callable[[str], Any]  # one flag's text -> value (an item, with repeat)
    load: Callable[[Any], Any]  # a file's value -> value
    metavar: str
    repeat: bool = False
    is_bool: bool = False
    help: str = ""
    is_path: bool = False  # a file name: relative to a config file's folder when it comes from one


PATH_KEY = "path"
"""The field metadata key that marks a path-valued field (`field(metadata={"path": True})`): see the module's
docstring."""


class _Unsupported(TypeError):
    pass


# ------------------------------------------------------------------------------------------------ types
def _region_codecs() -> dict[type, _Codec]:
    """Codecs of the push world's region types (`sims.push.Circle`, `Rect`, `Patch`): their text and file forms,
    the one kind of non-dataclass leaf a configuration holds."""
    import sims.push as push  # here: only a schema with a region loads the simulator (fmplan train loads none)

    def dump_region(r):
        if isinstance(r, push.Circle):
            return f"circle:{r.center[0]!r},{r.center[1]!r},{r.radius!r}"
        return f"rect:{r.lo[0]!r},{r.lo[1]!r},{r.hi[0]!r},{r.hi[1]!r}"

    def load_region(v):
        if isinstance(v, str):
            return push.parse_region(v)
        if isinstance(v, (list, tuple)) and len(v) == 3:  # [cx, cy, r]: a lesion as older config files wrote it
            return push.Circle((_load_float(v[0]), _load_float(v[1])), _load_float(v[2]))
        return push.region_from_json(v)

    def parse_patch(text: str):
        region, sep, friction = text.rpartition("@")
        if not sep:
            return push.Patch(push.parse_region(text), push.SLIPPERY_FRICTION)
        return push.Patch(push.parse_region(region), float(friction))

    def load_patch(v):
        if isinstance(v, str):
            return parse_patch(v)
        return push.Patch(load_region(v["region"]), float(v["friction"]))

    region = _Codec(push.parse_region, load_region, dump_region, "circle:cx,cy,r|rect:x0,y0,x1,y1")
    patch = _Codec(parse_patch, load_patch, lambda p: f"{dump_region(p.region)}@{p.friction!r}",
                   f"REGION[@friction, default {push.SLIPPERY_FRICTION}]")
    return {push.Circle: region, push.Rect: region, push.Patch: patch}


def _union_args(tp) -> tuple | None:
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        return typing.get_args(tp)
    return None


def _codec_of(tp) -> _Codec | None:
    """The codec of a `sims.push` region type or a union of them (sims.push is imported only for such a type, so
    `fmplan train` loads no simulator); None for any other type."""
    args = _union_args(tp) or (tp,)
    if not all(getattr(a, "__module__", None) == "sims.push" for a in args):
        return None
    codecs = _region_codecs()
    if all(a in codecs for a in args) and len({id(codecs[a]) for a in args}) == 1:
        return codecs[args[0]]
    return None


def _bool_text(text: str) -> bool:
    t = text.strip().lower()
    if t in ("true", "1", "yes", "on"):
        return True
    if t in ("false", "0", "no", "off"):
        return False
    raise ValueError(f"expected true or false, got {text!r}")


def _load_bool(v):
    if isinstance(v, bool):
        return v
    if isinstance(v, str):
        return _bool_text(v)
    raise ValueError(f"expected true or false, got {v!r}")


def _int32(v: int) -> int:
    """Every integer setting is a size, count or index of JAX's 32-bit integers: one beyond them is refused here,
    naming the limit, before it reaches a dataclass, numpy or XLA (a seed has its own range: `_seed_leaf`)."""
    if not -INT32_MAX - 1 <= v <= INT32_MAX:
        raise ValueError(f"{v} is beyond the 32-bit integers of JAX, [{-INT32_MAX - 1}, {INT32_MAX}]")
    return v


def _int_text(text: str) -> int:
    return _int32(int(text))


FLOAT32_MAX = 3.4028234663852886e38
"""The largest float32: JAX computes in float32 (x64 off), where a larger setting would be inf."""


def _float32(v: float) -> float:
    """Every float setting reaches JAX's float32: a finite one beyond its range (it would be inf there) or a
    nonzero one that it rounds to 0 is refused here, as `_int32` refuses integers. NaN and ±inf pass on to the
    dataclass, whose check names the field's range (and `build` refuses one that it lets through)."""
    if math.isfinite(v):
        if abs(v) > FLOAT32_MAX:
            raise ValueError(f"{v!r} is beyond the float32 range of JAX (|x| <= {FLOAT32_MAX:.4g}): it would be inf")
        if v != 0 and struct.unpack("<f", struct.pack("<f", v))[0] == 0:
            raise ValueError(f"{v!r} is below the smallest float32 of JAX (about 1.4e-45): it would be 0")
    return v


def _float_text(text: str) -> float:
    return _float32(float(text))


def _as_int(v) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise ValueError(f"expected an integer, got {v!r}")
    return v


def _load_int(v):
    return _int32(_as_int(v))


def _load_float(v):
    if isinstance(v, str) and v.strip().lower() in ("inf", "+inf", "-inf", "nan"):  # JSON has no inf
        return float(v)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"expected a number, got {v!r}")
    try:
        return _float32(float(v))
    except OverflowError:  # an integer beyond any float
        raise ValueError(f"{v} is beyond the float32 range of JAX (|x| <= {FLOAT32_MAX:.4g})") from None


def _load_str(v):
    if not isinstance(v, str):
        raise ValueError(f"expected a string, got {v!r}")
    return v


_SCALARS = {
    bool: (_bool_text, _load_bool, "BOOL"),
    int: (_int_text, _load_int, "INT"),
    float: (_float_text, _load_float, "FLOAT"),
    str: (str, _load_str, "TEXT"),
}


def _converter(tp) -> tuple[Callable, Callable, str, bool]:
    """(parse text, load file value, metavar, repeat) of a leaf type; raises _Unsupported."""
    if tp is Any:
        raise _Unsupported(tp)
    codec = _codec_of(tp)
    if codec is not None:
        return codec.parse, codec.load, codec.metavar, False
    if tp in _SCALARS:
        return _SCALARS[tp] + (False,)
    args = _union_args(tp)
    if args is not None:
        optional = type(None) in args
        rest = [a for a in args if a is not type(None)]
        convs = [_converter(a) for a in rest]
        if any(c[3] for c in convs) and len(convs) > 1:
            raise _Unsupported(tp)

        def first(index: int):
            def convert(v):
                if optional and (v is None or (isinstance(v, str) and v.strip().lower() in _NONE_WORDS)):
                    return None
                errors = []
                for c in convs:
                    try:
                        return c[index](v)
                    except (ValueError, TypeError, KeyError) as err:
                        errors.append(str(err))
                raise ValueError("; ".join(errors) or f"unexpected {v!r}")
            return convert

        metavar = "|".join(c[2] for c in convs) + ("|none" if optional else "")
        return first(0), first(1), metavar, bool(convs and convs[0][3])
    if typing.get_origin(tp) is tuple:
        items = typing.get_args(tp)
        if not items:
            raise _Unsupported(tp)
        variadic = len(items) == 2 and items[1] is Ellipsis
        elems = [items[0]] if variadic else list(items)
        convs = [_converter(e) for e in elems]
        if any(c[3] for c in convs):
            raise _Unsupported(tp)
        numeric = all(e in (int, float) for e in elems)

        def check_len(values):
            if not variadic and len(values) != len(elems):
                raise ValueError(f"expected {len(elems)} values, got {len(values)}")
            return values

        def elem(i):
            return convs[0] if variadic else convs[i]

        def load(v):
            if isinstance(v, str) and numeric:
                return parse(v)
            if not isinstance(v, (list, tuple)):
                raise ValueError(f"expected a list, got {v!r}")
            return tuple(elem(i)[1](x) for i, x in enumerate(check_len(list(v))))

        if numeric:
            def parse(text: str):
                parts = [t for t in text.replace(" ", "").split(",") if t != ""]
                return tuple(elem(i)[0](t) for i, t in enumerate(check_len(parts)))

            name = convs[0][2] if variadic else ",".join(c[2] for c in convs)
            return parse, load, f"{name},..." if variadic else name, False
        if variadic:  # strings, regions: one item per flag
            return convs[0][0], load, convs[0][2], True
        raise _Unsupported(tp)
    raise _Unsupported(tp)


def _hints(cls) -> dict[str, Any]:
    try:
        return typing.get_type_hints(cls)
    except Exception as err:  # noqa: BLE001 - an unresolvable annotation: no flags for that class
        raise _Unsupported(f"{cls.__name__}: {err}") from None


def _field_docs(cls) -> dict[str, str]:
    """One help sentence per field from the class docstring, then its dataclass bases' (a field documented where it
    is declared, e.g. `mppi.planner.SearchConfig`'s in `mppi.MPPIConfig`): see `_docstring_fields`."""
    names = {f.name for f in dataclasses.fields(cls)}
    out: dict[str, str] = {}
    for klass in cls.__mro__:
        if dataclasses.is_dataclass(klass):
            for name, text in _docstring_fields(klass.__dict__.get("__doc__") or "", names).items():
                out.setdefault(name, text)
    return out


def _docstring_fields(doc: str, names: set[str]) -> dict[str, str]:
    """One help sentence per field of `names` from a docstring: its sentences or `;`-separated clauses that start
    with field names (`name: text`, `a, b: text`, `a/b: text`, `name (unit): text`, `name text`). A long entry
    keeps its first sentence (never cut inside one); a unit in parentheses after the name ends the text."""
    doc = " ".join(doc.split())
    doc = re.sub(r"\b(Args|Arguments|Attributes|Fields|Parameters):\s", ". ", doc)
    entries: list[tuple[list[str], str, str]] = []
    for seg in re.split(r"(?<=[;.])\s+", doc):
        m = re.match(r"((?:\w+(?:, |/))*\w+)(\s*\([^)]*\))?(:\s|\s)", seg)
        heads = re.split(r", |/", m.group(1)) if m else []
        if heads and set(heads) <= names:
            unit = m.group(2).strip()[1:-1] if m.group(2) and m.group(3).startswith(":") else ""
            entries.append((heads, seg[m.end():] if m.group(3).startswith(":") else seg, unit))
        elif entries:
            entries[-1] = (entries[-1][0], f"{entries[-1][1]} {seg}", entries[-1][2])
    out: dict[str, str] = {}
    for heads, text, unit in entries:
        text = text.strip().rstrip(";.").strip()
        if len(text) > 110:
            text = _first_sentence(text)
        if unit:
            text = f"{text} ({unit})"
        for name in heads:
            out.setdefault(name, text)
    return out


def _first_sentence(text: str) -> str:
    """text up to its first ". " or "; " outside parentheses (not after "e.g." / "i.e."), or all of it."""
    depth = 0
    for i, ch in enumerate(text):
        depth += (ch == "(") - (ch == ")")
        if depth == 0 and ch in ".;" and text[i + 1 : i + 2] == " " and not text[max(0, i - 3) : i + 1] in ("e.g.", "i.e."):
            return text[:i]
    return text


def _is_nested(tp, value) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp) and dataclasses.is_dataclass(value)


def _join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name


def _walk(default, prefix: str, skip: Sequence[str]) -> tuple[dict[str, tuple[_Leaf, Any]], set[str]]:
    """Leaves {path: (leaf, default value)} and the nested-table paths of a dataclass instance."""
    leaves: dict[str, tuple[_Leaf, Any]] = {}
    tables: set[str] = set()
    hints = _hints(type(default))
    docs = _field_docs(type(default))
    for f in dataclasses.fields(default):
        if not f.init or f.name in skip or f.name.startswith("_"):
            continue
        path = _join(prefix, f.name)
        tp, value = hints.get(f.name, Any), getattr(default, f.name)
        if _is_nested(tp, value) and _codec_of(tp) is None:
            sub, subtables = _walk(value, path, ())
            leaves.update(sub)
            tables |= subtables | {path}
            continue
        help_text = f.metadata.get("help", docs.get(f.name, ""))
        if tp is int and (f.name == "seed" or f.name.endswith("_seed")):
            leaves[path] = (_seed_leaf(path, help_text), value)
            continue
        try:
            parse, load, metavar, repeat = _converter(tp)
        except _Unsupported:
            continue  # a callable, an array: not configurable from text
        is_path = bool(f.metadata.get(PATH_KEY))
        if is_path:
            if repeat or metavar not in ("TEXT", "TEXT|none"):
                raise TypeError(f"{type(default).__name__}.{f.name}: a path field is a str or str | None, got {tp}")
            parse, metavar = _path_text(parse), "FILE" + metavar[len("TEXT"):]
        metavar = f.metadata.get("metavar", metavar)  # how the text reads (a lesion: circle:cx,cy,r|rect:...)
        leaves[path] = (_Leaf(path, _parse_with_none(parse, tp, repeat), load, metavar, repeat, tp is bool,
                              help_text, is_path), value)
    return leaves, tables


def _seed_leaf(path: str, help_text: str) -> _Leaf:
    """A seed field (`seed`, `*_seed`): an integer in [0, `dynamics.checks.SEED_MAX`], the range `--help` shows."""
    name = path.rsplit(".", 1)[-1]
    return _Leaf(path, lambda text: check_seed(name, int(text)), lambda v: check_seed(name, _as_int(v)), "INT",
                 help=" ".join(t for t in (help_text, f"(0 .. {SEED_MAX})") if t))


def _path_text(parse):
    """A path field's flag parser: an empty file name refused (it would name the working directory)."""
    def convert(text: str):
        if not text.strip():
            raise ValueError("an empty file name")
        return parse(text)
    return convert


def _parse_with_none(parse, tp, repeat):
    if not repeat:
        return parse

    def item(text: str):
        return _CLEAR if text.strip().lower() in _NONE_WORDS else parse(text)
    return item


class Schema:
    """The parts of one command's configuration, their leaves (flags and file keys) and aliases.

    aliases: {extra flag: path}, e.g. {"--epochs": "fit.max_epochs"} (older or shorter names);
    choices: {path: allowed values} for `--help` and the check of a file's values.
    """

    def __init__(self, command: str, parts: Sequence[Part], aliases: Mapping[str, str] | None = None,
                 choices: Mapping[str, Sequence[str]] | None = None):
        self.command, self.parts = command, tuple(parts)
        self.aliases = dict(aliases or {})
        self.choices = {k: tuple(v) for k, v in (choices or {}).items()}
        self.leaves: dict[str, _Leaf] = {}
        self.defaults: dict[str, Any] = {}
        self.tables: set[str] = set()
        self.part_paths: list[list[str]] = []
        for part in self.parts:
            leaves, tables = _walk(part.default, part.key, part.skip)
            if part.key:
                tables.add(part.key)
            for path, (leaf, value) in leaves.items():
                if path in self.leaves:
                    raise ValueError(f"{command}: configuration field {path!r} defined twice")
                self.leaves[path], self.defaults[path] = leaf, value
            self.part_paths.append(list(leaves))
            self.tables |= tables
        clash = set(self.leaves) & self.tables
        if clash:
            raise ValueError(f"{command}: {sorted(clash)} are both a field and a table")
        for path in list(self.aliases.values()) + list(self.choices):
            if path not in self.leaves:
                raise ValueError(f"{command}: alias or choices for unknown field {path!r}")

    # --------------------------------------------------------------------------------------- flags
    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        """`--config FILE` and one flag per leaf (default SUPPRESS: only what is typed reaches args)."""
        paths = [p for p, leaf in self.leaves.items() if leaf.is_path]
        parser.add_argument("--config", metavar="FILE", default=None,
                            help="run configuration (TOML, YAML or JSON; e.g. the config.toml a run wrote); "
                                 "flags override it" + (
                                     f". Paths in it ({', '.join(paths)}) are relative to its folder, those of "
                                     "flags to the working directory" if paths else ""))
        aliases: dict[str, list[str]] = {}
        for flag, path in self.aliases.items():
            aliases.setdefault(path, []).append(flag)
        for part, paths in zip(self.parts, self.part_paths):
            cls = type(part.default)
            title = part.title or (f"--{part.key}.* ({cls.__module__}.{cls.__name__})" if part.key else None)
            target = parser.add_argument_group(title) if title else parser
            for path in paths:
                self._add_flag(target, path, aliases.get(path, []))
        parser.set_defaults(_config_schema=self)

    def _add_flag(self, target, path: str, aliases: list[str]) -> None:
        leaf = self.leaves[path]
        flags = ["--" + path.replace("_", "-")] + aliases
        text = (leaf.help + " " if leaf.help else "") + f"(default: {_show(self.defaults[path])})"
        if leaf.repeat:
            text += "; repeat the flag for more"
        kw: dict[str, Any] = dict(dest=DEST_PREFIX + path, default=argparse.SUPPRESS, help=text.replace("%", "%%"))
        if leaf.is_bool:
            target.add_argument(*flags, action=argparse.BooleanOptionalAction, **kw)
            return
        kw.update(type=_flag_type(leaf), metavar=leaf.metavar)
        if path in self.choices:
            kw.update(choices=self.choices[path], metavar="{" + ",".join(self.choices[path]) + "}")
        target.add_argument(*flags, action="append" if leaf.repeat else "store", **kw)

    # --------------------------------------------------------------------------------------- values
    def explicit(self, args: argparse.Namespace) -> dict[str, Any]:
        """The values typed on the command line, {path: value}."""
        out = {}
        for dest, value in vars(args).items():
            if dest.startswith(DEST_PREFIX):
                path = dest[len(DEST_PREFIX):]
                if self.leaves[path].repeat:
                    items = list(value)
                    while _CLEAR in items:
                        items = items[items.index(_CLEAR) + 1:]
                    value = tuple(items)
                out[path] = value
        return out

    def load_file(self, path: str | Path) -> dict[str, Any]:
        """A config file's values, {path: value}: unknown keys, wrong types and another command's file refused."""
        doc = read_config_file(path)
        meta = doc.pop(META_KEY, None)
        if isinstance(meta, dict) and meta.get("command") not in (None, self.command):
            raise ValueError(f"{path}: a configuration of `fmplan {meta.get('command')}`, not of `fmplan {self.command}`")
        values: dict[str, Any] = {}
        unknown: list[str] = []

        def walk(d: dict, prefix: str):
            for k, v in d.items():
                p = _join(prefix, str(k).replace("-", "_"))
                if p in self.leaves:
                    values[p] = self._load(p, v, path)
                elif p in self.tables and isinstance(v, dict):
                    walk(v, p)
                else:
                    unknown.append(p)

        walk(doc, "")
        if unknown:
            known = sorted(self.leaves)
            hints = [f"{u} (did you mean {m[0]}?)" if (m := difflib.get_close_matches(u, known, 1)) else u
                     for u in unknown]
            raise ValueError(f"{path}: unknown configuration key(s) for fmplan {self.command}: {', '.join(hints)}")
        return values

    def _load(self, path: str, v: Any, where) -> Any:
        leaf = self.leaves[path]
        try:
            value = leaf.load(v)
        except (ValueError, TypeError, KeyError) as err:
            raise ValueError(f"{where}: {path}: {err}") from None
        if path in self.choices and value not in self.choices[path]:
            raise ValueError(f"{where}: {path} must be one of {self.choices[path]}, got {value!r}")
        if leaf.is_path and isinstance(value, str):
            if not value.strip():
                raise ValueError(f"{where}: {path}: an empty file name")
            value = str(Path(where).parent / value)  # an absolute value stays as it is
        return value

    def values(self, args: argparse.Namespace) -> dict[str, Any]:
        """File values overridden by explicit flags, {path: value} (defaults not included)."""
        merged = self.load_file(args.config) if getattr(args, "config", None) is not None else {}
        merged.update(self.explicit(args))
        return merged

    # --------------------------------------------------------------------------------------- output
    def document(self, instances: Sequence[Any], extra: Mapping[str, Any] | None = None) -> dict:
        """The resolved configuration as a nested dict of plain values. instances: one dataclass instance per
        part, in the parts' order; fields not exposed are left out; `extra`: more top-level values."""
        if len(instances) != len(self.parts):
            raise ValueError(f"{self.command}: {len(self.parts)} parts, {len(instances)} instances")
        doc: dict[str, Any] = {}
        for part, paths, inst in zip(self.parts, self.part_paths, instances):
            for path in paths:
                _set(doc, path, _plain(_get(inst, path[len(part.key) + 1:] if part.key else path)))
        for k, v in (extra or {}).items():
            doc[k] = _plain(v)
        return doc


def _get(obj, dotted: str):
    for name in dotted.split("."):
        obj = getattr(obj, name)
    return obj


def _set(doc: dict, dotted: str, value) -> None:
    *heads, last = dotted.split(".")
    for h in heads:
        doc = doc.setdefault(h, {})
    doc[last] = value


def _plain(v):
    """A leaf value as TOML/JSON data: tuples as lists, regions as their spec text, None kept."""
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    codec = _codec_of(type(v))
    if codec is not None:
        return codec.dump(v)
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {f.name: _plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
    if hasattr(v, "tolist"):
        return v.tolist()
    return str(v)


def _show(v) -> str:
    p = _plain(v)
    if p is None:
        return "none"
    if isinstance(p, list):
        return ",".join(_show(x) for x in p) if p else "none"
    return str(p).lower() if isinstance(p, bool) else str(p)


def _flag_type(leaf: _Leaf):
    def convert(text: str):
        try:
            return leaf.parse(text)
        except (ValueError, TypeError, KeyError) as err:
            raise argparse.ArgumentTypeError(f"{text!r}: {err}") from None
    convert.__name__ = leaf.metavar
    return convert


# ------------------------------------------------------------------------------------------------ build
def build(base, values: Mapping[str, Any], prefix: str = ""):
    """`base` (a dataclass instance) with the values under `prefix` set, nested dataclasses rebuilt the same
    way; the dataclass validates the result (ValueError). values: {dotted path: value}.

    A NaN or ±inf among the values (a number or a tuple's entry) that the dataclass let through is refused
    after its own check (whose message names the field's range comes first): no setting of fmplan's is NaN
    or infinite (None stands for "unset").
    """
    hints = _hints(type(base))
    changes = {}
    given = []
    for f in dataclasses.fields(base):
        if not f.init:
            continue
        path = _join(prefix, f.name)
        current = getattr(base, f.name)
        if path in values:
            changes[f.name] = values[path]
            given.append(path)
        elif _is_nested(hints.get(f.name), current) and any(p.startswith(path + ".") for p in values):
            changes[f.name] = build(current, values, path)
    made = dataclasses.replace(base, **changes) if changes else base
    for path in given:
        v = values[path]
        if any(isinstance(x, float) and not math.isfinite(x) for x in (v if isinstance(v, tuple) else (v,))):
            raise ValueError(f"{path} must be finite, got {v!r} (no setting is NaN or infinite)")
    return made


def resolve_args(args: argparse.Namespace) -> dict[str, Any]:
    """Merge the --config file and the explicit flags of a parsed command (whose parser got
    `Schema.add_arguments`): sets `args.config_values` ({path: value}) and, for every top-level field,
    `args.<field>` (its file or flag value, else the default). Returns the values."""
    schema: Schema = args._config_schema
    values = schema.values(args)
    args.config_values = values
    for path in schema.leaves:
        if "." not in path:
            setattr(args, path, values.get(path, schema.defaults[path]))
    return values


# ------------------------------------------------------------------------------------------------ files
def read_config_file(path: str | Path) -> dict:
    """A config file as a dict: TOML (.toml), YAML (.yaml/.yml, if PyYAML is importable) or JSON (.json)."""
    path = check_input_file(path, "a config file")
    suffix = path.suffix.lower()
    if suffix not in (".toml", ".yaml", ".yml", ".json"):
        raise ValueError(f"{path}: a config file is .toml, .yaml/.yml or .json, got {suffix or 'no suffix'!r}")
    if suffix in (".yaml", ".yml"):
        try:
            import yaml
        except ImportError:
            raise ValueError(f"{path}: reading YAML needs PyYAML (pip install pyyaml); or give a .toml file") from None
    try:
        text = path.read_text("utf-8")
        if suffix == ".toml":
            doc = tomllib.loads(text)
        elif suffix == ".json":
            doc = json.loads(text)
        else:
            doc = yaml.safe_load(text)
    except Exception as err:  # noqa: BLE001 - not UTF-8, or tomllib/json/yaml parse errors (some are ValueErrors)
        raise ValueError(f"{path}: not a readable config file: {err}") from None
    if doc is None:
        doc = {}
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: a config file holds a table of keys, got {type(doc).__name__}")
    return doc


def _toml_key(k: str) -> str:
    return k if k and all(c.isalnum() or c in "_-" for c in k) else json.dumps(k)


def _toml_value(v) -> str:
    if v is None:
        return '"none"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} to TOML: {v!r}")


def to_toml(doc: Mapping[str, Any], header: str = "") -> str:
    """TOML text of a nested dict of plain values (tables after the keys; None as "none")."""
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]

    def table(d: Mapping[str, Any], name: str):
        scalars = [(k, v) for k, v in d.items() if not isinstance(v, dict)]
        subs = [(k, v) for k, v in d.items() if isinstance(v, dict)]
        if name:
            lines.append("")
            lines.append(f"[{name}]")
        lines.extend(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in scalars)
        for k, v in subs:
            table(v, f"{name}.{_toml_key(k)}" if name else _toml_key(k))

    table(doc, "")
    return "\n".join(lines).lstrip("\n") + "\n"


def write_config(path: str | Path, schema: Schema, instances: Sequence[Any],
                 extra: Mapping[str, Any] | None = None) -> Path:
    """Write the resolved configuration of a run as TOML (atomically); `fmplan <command> --config path`
    reads it back. instances: one dataclass instance per part of the schema (see `Schema.document`)."""
    doc = schema.document(instances, extra)
    paths = [p for p, leaf in schema.leaves.items() if leaf.is_path]
    for p in paths:
        *heads, last = p.split(".")
        table = doc
        for h in heads:
            table = table.get(h, {})
        if isinstance(table.get(last), str) and table[last]:
            table[last] = relative_to_folder(table[last], Path(path).parent)
    doc[META_KEY] = {"command": schema.command, "version": __version__}
    header = (f"fmplan {schema.command}: the resolved configuration of a run (dataclass defaults < --config file "
              f"< flags).\nRepeat it: fmplan {schema.command} --config {Path(path).name} [--out ANOTHER]. "
              "\"none\" stands for None (TOML has no null).")
    if paths:
        header += (f"\nPaths ({', '.join(paths)}) are relative to this file's folder (or absolute), as fmplan reads "
                   "them from a config file; on the command line they are relative to the working directory.")
    text = to_toml(doc, header)

    tomllib.loads(text)  # what we write, we can read
    return atomic_write_text(path, text)


def relative_to_folder(path: str | Path, folder: str | Path) -> str:
    """path (relative to the working directory, or absolute) as a path relative to `folder` ("/" separated), or
    absolute where none leads there (another drive)."""
    target = os.path.abspath(path)
    try:
        return Path(os.path.relpath(target, os.path.abspath(folder))).as_posix()
    except ValueError:  # Windows: another drive
        return target


def config_path(out: str | Path, folder: bool) -> Path:
    """Where a run's resolved config goes: `out/config.toml` for a folder of results, else beside the file
    (`data.npz` -> `data.config.toml`)."""
    out = Path(out)
    return out / "config.toml" if folder else out.with_name(out.stem + ".config.toml")
