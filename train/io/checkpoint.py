"""Model checkpoints: a trained E-MDN or GP with its constructor arguments, in one atomic file.

Layout: the magic line `FMPLAN-MODEL\\n`, an 8-byte little-endian header length, a UTF-8 JSON header
({"format", "version", "kind", "config", "meta", "payload_sha256", "payload_bytes"}), then the
parameters as a `flax.serialization` msgpack payload (arrays only: never pickle). The header is strict
JSON (a NaN in `meta` is written as null) and carries the content hash of header and parameters
(`train.io.data.CONTENT_HASH`: SHA-256 over the canonical header JSON without it and each parameter array's
"a/b" name, dtype, shape and bytes). `save_model` refuses parameters holding NaN or inf, and replacing
a file that fmplan did not write unless `force`. `load_model` refuses a file without the magic line, of
another format, a newer version, a damaged payload (hash), when `kind` is given another kind of model, a
header whose config has unknown, missing or wrongly typed keys (named), parameters of another shape or member
count than the config's, and non-finite parameters, each with a ValueError saying so; last, a file whose header
or parameters were edited after fmplan wrote it (a prior setting, an encoding field: it would load and predict
other values without a word), by its content hash. A checkpoint written before the content hash loads with a
warning.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import json
import os
import struct
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from dynamics.checks import check_choice, nonfinite_leaf
from dynamics.emdn import EMDN, LEGACY
from dynamics.encoding import Normaliser
from dynamics.gp import GP, Hyper, from_normalised
from train.io.data import (
    atomic_write_bytes,
    check_content_hash,
    check_input_file,
    check_output_file,
    flat_arrays,
    to_json,
    with_content_hash,
)

MAGIC = b"FMPLAN-MODEL\n"
MODEL_FORMAT = "fmplan.model"
MODEL_VERSION = 1
KINDS = ("emdn", "gp")
ENCODING_MODULES = {"push": "sims.push"}
"""The module that defines (and registers) each of fmplan's E-MDN encodings beyond the default, imported
when a checkpoint names it (`dynamics.encoding.encoding_from_dict`)."""


def _payload(kind: str, model, params) -> dict:
    """The arrays to store, as a nested dict of numpy arrays."""
    if kind == "emdn":
        return serialization.to_state_dict(params)
    state = params
    return {
        "x_train": state.x_train,
        "y_train": state.y_train,
        "hyper": {"lengthscale": state.hyper.lengthscale, "signal_var": state.hyper.signal_var,
                  "noise_var": state.hyper.noise_var},
        "in_norm": {"mean": state.in_norm.mean, "std": state.in_norm.std},
        "out_norm": {"mean": state.out_norm.mean, "std": state.out_norm.std},
        "jitter": state.jitter,
    }


def _kind_of(model) -> str:
    if isinstance(model, EMDN):
        return "emdn"
    if isinstance(model, GP):
        return "gp"
    raise ValueError(f"model must be a dynamics.emdn.EMDN or dynamics.gp.GP, got {type(model).__name__}")


def save_model(path: str | os.PathLike, model, params, meta: dict[str, Any] | None = None, force: bool = False) -> Path:
    """Write `model` (EMDN or GP) and its `params` (EMDN params dict or GPState) atomically to `path`.

    meta: extra JSON-able information (data file, seed, training history summary, ...).
    force: replace an existing file at path that fmplan did not write; one that it wrote (a checkpoint, a
    dataset, ...) is replaced without (`train.io.data.check_output_file`).
    """
    check_output_file(path, force)
    kind = _kind_of(model)
    arrays = _payload(kind, model, params)
    arrays = _to_numpy(arrays)
    _check_finite_arrays(arrays, f"cannot save {path}")
    payload = serialization.msgpack_serialize(arrays)
    header = {
        "format": MODEL_FORMAT,
        "version": MODEL_VERSION,
        "kind": kind,
        "config": model.config_dict(),
        "meta": meta or {},
        "payload_bytes": len(payload),
        "payload_sha256": hashlib.sha256(payload).hexdigest(),
    }
    header = with_content_hash(header, flat_arrays(arrays))  # over the header as strict JSON: NaN/inf in meta null
    head = to_json(header).encode("utf-8")
    return atomic_write_bytes(path, MAGIC + struct.pack("<Q", len(head)) + head + payload)


def read_header(path: str | os.PathLike) -> dict:
    """The JSON header of a model file, validated as in `load_model` and checked against the content hash of
    header and parameters (`train.io.data.check_content_hash`: an edited file is refused)."""
    header, arrays = read_checkpoint(path)
    check_content_hash(path, header, flat_arrays(arrays))
    return header


def read_checkpoint(path: str | os.PathLike) -> tuple[dict, dict]:
    """(header, payload as a nested dict of arrays) of a model file: the header validated and the payload's size
    and checksum checked as in `load_model`; the content hash is not checked (the caller does:
    `train.io.data.check_content_hash` or `content_intact`)."""
    header, body = _read(path)
    return header, _restore(path, body)


def _restore(path, body: bytes) -> dict:
    try:
        arrays = serialization.msgpack_restore(body)
    except Exception as err:  # msgpack raises several types on bad bytes
        raise ValueError(f"{path}: checkpoint payload is not readable: {err}") from None
    if not isinstance(arrays, dict):
        raise ValueError(f"{path}: checkpoint payload has an unexpected structure ({type(arrays).__name__})")
    return arrays


def _read(path, payload: bool = True):
    path = check_input_file(path, "a model checkpoint (from fmplan train)")
    data = path.read_bytes()
    if not data.startswith(MAGIC):
        raise ValueError(f"{path}: not an fmplan model checkpoint (no {MAGIC[:-1].decode()} signature)")
    off = len(MAGIC)
    if len(data) < off + 8:
        raise ValueError(f"{path}: truncated model checkpoint")
    (n_head,) = struct.unpack("<Q", data[off : off + 8])
    off += 8
    if len(data) < off + n_head:
        raise ValueError(f"{path}: truncated model checkpoint (header)")
    try:
        header = json.loads(data[off : off + n_head].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: corrupt checkpoint header: {err}") from None
    if not isinstance(header, dict) or header.get("format") != MODEL_FORMAT:
        raise ValueError(f"{path}: not an {MODEL_FORMAT} file")
    version = header.get("version")
    if not isinstance(version, int) or not 1 <= version <= MODEL_VERSION:
        raise ValueError(f"{path}: checkpoint version {version!r} is not supported (this fmplan reads <= {MODEL_VERSION})")
    if header.get("kind") not in KINDS:
        raise ValueError(f"{path}: unknown model kind {header.get('kind')!r} (known: {', '.join(KINDS)})")
    for key, types_, what in (("config", dict, "an object"), ("meta", dict, "an object"),
                              ("payload_bytes", int, "an integer"), ("payload_sha256", str, "a string")):
        if key in header and not isinstance(header[key], types_):
            raise ValueError(f"{path}: checkpoint header's {key!r} must be {what}, got {type(header[key]).__name__}")
    if not isinstance(header.get("config"), dict):
        raise ValueError(f"{path}: checkpoint header lacks 'config'")
    body = data[off + n_head :]
    if payload:
        if len(body) != header.get("payload_bytes") or hashlib.sha256(body).hexdigest() != header.get("payload_sha256"):
            raise ValueError(f"{path}: checkpoint payload is damaged (size or checksum mismatch)")
    return header, body


def load_model(path: str | os.PathLike, kind: str | None = None):
    """Read a checkpoint -> (model, params): (EMDN, params dict) or (GP, GPState bound to the GP).

    kind: "emdn" or "gp" to insist on one kind (a ValueError names the kind found otherwise). The file's
    structure, config and parameters are checked first (a message names what is wrong), then its content hash
    (`train.io.data.check_content_hash`): a file edited after fmplan wrote it is refused.
    """
    if kind is not None:
        check_choice("kind", kind, KINDS)
    header, body = _read(path)
    found = header["kind"]
    if kind is not None and found != kind:
        raise ValueError(f"{path}: checkpoint holds a {found!r} model, expected {kind!r}")
    arrays = _restore(path, body)
    model, params = _rebuild(path, found, header["config"], arrays)
    check_content_hash(path, header, flat_arrays(arrays))
    return model, params


def _rebuild(path, found: str, config: dict, arrays: dict):
    """(model, params) of a checkpoint's kind, config and restored payload; a ValueError names what does not fit."""
    _check_finite_arrays(arrays, str(path))
    encoding = config.get("encoding") if isinstance(config, dict) else None
    if isinstance(encoding, dict) and encoding.get("name") in ENCODING_MODULES:
        importlib.import_module(ENCODING_MODULES[encoding["name"]])
    if found == "emdn":
        _check_config(path, EMDN, config)
        # written before the E-MDN had these fields: their values then (the defaults since differ)
        config = {k: LEGACY[k] for k in ("activation", "residual", "prior_centred")} | config
        try:
            model = EMDN(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in config.items()})
        except (TypeError, ValueError) as err:
            raise ValueError(f"{path}: checkpoint's E-MDN config is not valid: {err}") from None
        net = arrays.get("net") if isinstance(arrays, dict) else None
        held = {np.shape(a)[0] if np.ndim(a) else None for a in jax.tree_util.tree_leaves(net)} if net else set()
        if held and held != {model.members}:
            raise ValueError(f"{path}: checkpoint config says members={model.members} but its parameters hold "
                             f"{sorted(held, key=str)} member(s)")
        template = model.init(jax.random.PRNGKey(0))
        _check_tree(path, template, arrays)
        params = serialization.from_state_dict(template, arrays)
        params = jax.tree_util.tree_map(jnp.asarray, params)
        return model, params

    _check_config(path, GP, config)
    try:
        model = GP(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in config.items()})
    except (TypeError, ValueError) as err:
        raise ValueError(f"{path}: checkpoint's GP config is not valid: {err}") from None
    try:
        h = arrays["hyper"]
        state = from_normalised(
            jnp.asarray(arrays["x_train"]),
            jnp.asarray(arrays["y_train"]),
            Hyper(jnp.asarray(h["lengthscale"]), jnp.asarray(h["signal_var"]), jnp.asarray(h["noise_var"])),
            Normaliser(jnp.asarray(arrays["in_norm"]["mean"]), jnp.asarray(arrays["in_norm"]["std"])),
            Normaliser(jnp.asarray(arrays["out_norm"]["mean"]), jnp.asarray(arrays["out_norm"]["std"])),
            float(arrays["jitter"]),
        )
    except (KeyError, TypeError) as err:
        raise ValueError(f"{path}: GP checkpoint lacks {err}") from None
    except ValueError as err:
        raise ValueError(f"{path}: GP checkpoint's arrays do not fit together: {err}") from None
    try:
        return model, model.attach(state)
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from None


def _check_finite_arrays(tree, where: str) -> None:
    """Refuse NaN or inf in any floating array of a nested dict (the payload), naming the first one."""
    bad = nonfinite_leaf(tree)
    if bad is not None:
        raise ValueError(f"{where}: parameter {bad[0]} holds NaN or inf ({bad[1]} of {bad[2]} entries); a model with "
                         "non-finite parameters predicts NaN")


def _check_config(path, cls, config: dict) -> None:
    """A checkpoint header's config against the dataclass `cls` (EMDN or GP) it rebuilds: every key known,
    every required one present, each value of its field's type; a ValueError names the key otherwise."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(config) - set(fields))
    if unknown:
        raise ValueError(f"{path}: checkpoint config has unknown key(s) {unknown} for {cls.__name__} "
                         f"(known: {', '.join(fields)})")
    missing = [n for n, f in fields.items() if n not in config
               and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    if missing:
        raise ValueError(f"{path}: checkpoint config lacks required key(s) {missing} for {cls.__name__}")

    def number(v):
        return isinstance(v, (int, float)) and not isinstance(v, bool)

    def integer(v):
        return isinstance(v, int) and not isinstance(v, bool)

    checks = {"int": (integer, "an integer"), "float": (number, "a number"), "bool": (lambda v: isinstance(v, bool), "true or false"),
              "str": (lambda v: isinstance(v, str), "a string"),
              "tuple[int, ...]": (lambda v: isinstance(v, list) and all(integer(e) for e in v), "a list of integers")}
    for name, v in config.items():
        kinds = [t.strip() for t in str(fields[name].type).split("|")]
        if v is None and "None" in kinds:
            continue
        known = [checks[k] for k in kinds if k in checks]
        if "Encoding" in kinds:
            known.append((lambda v: isinstance(v, dict), "an encoding object"))
        if known and not any(ok(v) for ok, _ in known):
            want = " or ".join([w for _, w in known] + (["null"] if "None" in kinds else []))
            raise ValueError(f"{path}: checkpoint config key {name!r} must be {want}, got {v!r}")


def _to_numpy(tree):
    if isinstance(tree, dict):
        return {k: _to_numpy(v) for k, v in tree.items()}
    return np.asarray(tree)


def _check_tree(path, template, arrays) -> None:
    """Refuse a payload whose structure or array shapes differ from the model's."""
    want = serialization.to_state_dict(template)
    flat_w = {jax.tree_util.keystr(k): v for k, v in jax.tree_util.tree_leaves_with_path(want)}
    try:
        flat_a = {jax.tree_util.keystr(k): v for k, v in jax.tree_util.tree_leaves_with_path(arrays)}
    except Exception:
        raise ValueError(f"{path}: checkpoint payload has an unexpected structure") from None
    if set(flat_w) != set(flat_a):
        missing = sorted(set(flat_w) - set(flat_a))[:3]
        extra = sorted(set(flat_a) - set(flat_w))[:3]
        raise ValueError(f"{path}: checkpoint parameters do not fit the model (missing {missing}, unexpected {extra})")
    for k, v in flat_w.items():
        if np.shape(flat_a[k]) != np.shape(v):
            raise ValueError(f"{path}: parameter {k} has shape {np.shape(flat_a[k])}, model needs {np.shape(v)}")
