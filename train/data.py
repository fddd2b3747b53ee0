"""Files: transition datasets (`.npz` + JSON header) and the atomic-write helpers every fmplan file goes through.

A dataset file is a NumPy `.npz` archive holding the float32 arrays `x`, `u`, `x_next` and one more
entry, `header`, a JSON document (as a uint8 array) with `format`, `version`, the world config, the
lesions and the seed. Files are written to a temporary name beside the target and renamed into place,
so a crash never leaves half a file; they are read with `allow_pickle=False`, and anything that is not
an fmplan dataset of a known version is refused with a message saying why.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

DATASET_FORMAT = "fmplan.push-dataset"
DATASET_VERSION = 1


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write `data` to `path` atomically (temp file in the same folder, fsync, rename). Returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_umask())  # mkstemp makes 0600; a written file gets the umask's mode
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """`atomic_write_bytes` for UTF-8 text."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def _strict(o):
    """o with NaN/inf as None, dataclasses as dicts and NumPy/JAX values as Python values, recursively."""
    if dataclasses.is_dataclass(o) and not isinstance(o, type):
        return _strict(dataclasses.asdict(o))
    if isinstance(o, dict):
        return {str(k): _strict(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_strict(v) for v in o]
    if isinstance(o, np.ndarray):
        return _strict(o.tolist())
    if isinstance(o, (np.integer, np.bool_)):
        return o.item()
    if isinstance(o, (float, np.floating)):
        v = float(o)
        return v if math.isfinite(v) else None
    if hasattr(o, "__array__") and getattr(o, "shape", None) is not None:  # a JAX array
        return _strict(np.asarray(o))
    return o


def to_json(obj: Any) -> str:
    """Strict JSON text (RFC 8259) of obj: NaN and ±inf become null, NumPy and JAX values plain numbers;
    anything else that `json` cannot write raises TypeError. The one JSON writer of fmplan."""
    return json.dumps(_strict(obj), indent=2, sort_keys=True, allow_nan=False)


def write_json(path: str | os.PathLike, obj: Any) -> Path:
    """Write `to_json(obj)` to path atomically. Returns the path."""
    return atomic_write_text(path, to_json(obj) + "\n")


def atomic_save_figure(fig, path: str | os.PathLike, **kwargs) -> Path:
    """Save a matplotlib figure atomically; the format follows the path's suffix (PNG by default)."""
    path = Path(path)
    buf = io.BytesIO()
    fig.savefig(buf, format=(path.suffix.lstrip(".") or "png"), **kwargs)
    return atomic_write_bytes(path, buf.getvalue())


def npz_bytes(arrays: dict[str, np.ndarray], header: dict[str, Any]) -> bytes:
    """An `.npz` archive of `arrays` plus `header` as a JSON entry named `header`."""
    buf = io.BytesIO()
    payload = dict(arrays)
    payload["header"] = np.frombuffer(json.dumps(header, sort_keys=True).encode("utf-8"), np.uint8)
    np.savez(buf, **payload)
    return buf.getvalue()


def read_npz(path: str | os.PathLike, expected_format: str, max_version: int) -> tuple[dict[str, np.ndarray], dict]:
    """Read an fmplan `.npz` file: its arrays and JSON header, refusing foreign, broken or newer files."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as err:
        raise ValueError(f"{path}: not a readable fmplan file (truncated or not an .npz archive): {err}") from None
    if "header" not in arrays:
        raise ValueError(f"{path}: not an fmplan file (no header entry)")
    try:
        header = json.loads(arrays.pop("header").tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: corrupt header: {err}") from None
    if not isinstance(header, dict) or header.get("format") != expected_format:
        found = header.get("format") if isinstance(header, dict) else type(header).__name__
        raise ValueError(f"{path}: not a {expected_format} file (format is {found!r})")
    version = header.get("version")
    if not isinstance(version, int) or version < 1 or version > max_version:
        raise ValueError(f"{path}: {expected_format} version {version!r} is not supported (this fmplan reads <= {max_version})")
    return arrays, header


def save_dataset(path: str | os.PathLike, ds, meta: dict[str, Any] | None = None) -> Path:
    """Save a `dynamics.data.Dataset` with a JSON header (`meta`: config, lesions, seed, ...; JSON-able)."""
    from dynamics.data import Dataset

    if not isinstance(ds, Dataset):
        raise ValueError(f"ds must be a dynamics.data.Dataset (sims.push.Dataset), got {type(ds).__name__}")
    arrays = {k: np.asarray(getattr(ds, k), np.float32) for k in Dataset._fields}
    _check_dataset_arrays(arrays, str(path))
    header = {"format": DATASET_FORMAT, "version": DATASET_VERSION, "n": int(arrays["x"].shape[0]), "meta": meta or {}}
    return atomic_write_bytes(path, npz_bytes(arrays, header))


def load_dataset(path: str | os.PathLike):
    """Load a dataset saved by `save_dataset` -> (dynamics.data.Dataset, meta); imports no simulator."""
    import jax.numpy as jnp

    from dynamics.data import Dataset

    arrays, header = read_npz(path, DATASET_FORMAT, DATASET_VERSION)
    missing = [k for k in Dataset._fields if k not in arrays]
    if missing:
        raise ValueError(f"{path}: dataset lacks arrays {missing}")
    _check_dataset_arrays(arrays, str(path))
    if header.get("n") != arrays["x"].shape[0]:
        raise ValueError(f"{path}: header says n={header.get('n')} but the file holds {arrays['x'].shape[0]} rows")
    ds = Dataset(*(jnp.asarray(arrays[k], jnp.float32) for k in Dataset._fields))
    return ds, header.get("meta", {})


def _check_dataset_arrays(arrays: dict[str, np.ndarray], where: str) -> None:
    x, u, xn = arrays["x"], arrays["u"], arrays["x_next"]
    n = x.shape[0] if x.ndim == 2 else -1
    if n <= 0 or u.ndim != 2 or u.shape[0] != n or xn.shape != x.shape:
        raise ValueError(f"{where}: dataset arrays must be x (n, dx), u (n, du), x_next (n, dx) with n > 0; "
                         f"got {x.shape}, {u.shape}, {xn.shape}")
    for k, a in arrays.items():
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{where}: dataset array {k} holds NaN or inf")
