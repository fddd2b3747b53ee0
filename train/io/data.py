"""Files: transition datasets (`.npz` + JSON header) and the atomic-write helpers every fmplan file goes through.

A dataset file is a NumPy `.npz` archive holding the float32 arrays `x`, `u`, `x_next` and one more
entry, `header`, a JSON document (as a uint8 array) with `format`, `version`, the world config, the
lesions and the seed. Files are written to a temporary name beside the target and renamed into place,
so a crash never leaves half a file; they are read with `allow_pickle=False`, and anything that is not
an fmplan dataset of a known version is refused with a message saying why.

Every `.npz` of fmplan's (datasets, episodes: `npz_bytes`) and every checkpoint (`train.io.checkpoint`) carries a
content hash in its header (`CONTENT_HASH`: SHA-256 over the canonical header JSON without that field and each
array's name, dtype, shape and bytes, `content_hash`); a file whose header or arrays were changed after fmplan
wrote it is refused (`check_content_hash`), as its values can no longer be trusted. Files written before the
hash existed load with a warning.

Outputs are checked before the work (`check_output_file`, `check_output_dir`): an existing file is replaced
only when fmplan wrote it (`written_by_fmplan`, which reads the mark each format carries: a JSON header or
provenance, a TOML `[fmplan]` table, figure metadata, a GIF comment) or with `--force`.
"""

from __future__ import annotations

import contextvars
import dataclasses
import hashlib
import io
import json
import logging
import math
import os
import re
import tempfile
import tomllib
import zipfile
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import numpy as np
from PIL import Image

from dynamics._version import __version__
from dynamics.data import Dataset

DATASET_FORMAT = "fmplan.push-dataset"
DATASET_VERSION = 1

CONFIG_META_KEY = "fmplan"  # a resolved config.toml's [fmplan] table: the command that wrote it and the version


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write `data` to `path` atomically (temp file in the same folder, fsync, rename). Returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    for manifest in _RECORDING.get():  # listed before it exists: a crash leaves no unlisted file of ours
        manifest.add(path)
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


# ------------------------------------------------------------------------------------------------
# Outputs: checked before the work; folders that fmplan may replace carry a manifest of what it wrote
# ------------------------------------------------------------------------------------------------
MANIFEST_NAME = ".fmplan-manifest.json"
MANIFEST_FORMAT = "fmplan.manifest"
MANIFEST_VERSION = 1
_RECORDING: contextvars.ContextVar[tuple["Manifest", ...]] = contextvars.ContextVar("fmplan_manifests", default=())


class Manifest:
    """The files one run wrote into `folder`, kept in `folder/.fmplan-manifest.json`.

    While `with Manifest(folder):` is active, every file written through `atomic_write_bytes` under the
    folder is added to the manifest (rewritten atomically *before* the file itself is written), so the
    manifest always lists every file of ours. `check_output_dir(..., fresh=True)` and
    `prepare_output_dir` use it: `--force` removes only listed files, never a folder's other contents.
    """

    def __init__(self, folder: str | os.PathLike):
        self.folder = Path(folder)
        self._root = self.folder.resolve()
        self.files: list[str] = []
        self._token = None

    def add(self, path: str | os.PathLike) -> None:
        """List path (a file under the folder; others are ignored) and rewrite the manifest."""
        try:
            rel = Path(path).resolve().relative_to(self._root).as_posix()
        except ValueError:
            return
        if rel == MANIFEST_NAME or rel in self.files:
            return
        self.files.append(rel)
        self.write()

    def write(self) -> None:
        doc = {"format": MANIFEST_FORMAT, "version": MANIFEST_VERSION, "files": sorted(self.files)}
        token = _RECORDING.set(())  # the manifest does not list itself
        try:
            write_json(self.folder / MANIFEST_NAME, doc)
        finally:
            _RECORDING.reset(token)

    def __enter__(self) -> "Manifest":
        self.folder.mkdir(parents=True, exist_ok=True)
        self.write()
        self._token = _RECORDING.set(_RECORDING.get() + (self,))
        return self

    def __exit__(self, *exc) -> None:
        _RECORDING.reset(self._token)


def read_manifest(folder: str | os.PathLike) -> list[str] | None:
    """The relative paths listed in folder's manifest, or None where it has none; a broken one is refused."""
    path = Path(folder) / MANIFEST_NAME
    if not path.is_file():
        return None
    try:
        doc = json.loads(path.read_text("utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: unreadable fmplan manifest ({err}); remove the folder by hand") from None
    files = doc.get("files") if isinstance(doc, dict) and doc.get("format") == MANIFEST_FORMAT else None
    if not isinstance(files, list) or not all(isinstance(f, str) for f in files):
        raise ValueError(f"{path}: not an fmplan manifest; remove the folder by hand")
    if any(Path(f).is_absolute() or ".." in Path(f).parts for f in files):
        raise ValueError(f"{path}: the manifest lists a path outside its folder; refusing to use it")
    return files


def _check_parent_writable(path: Path) -> None:
    """path's folder must exist and be writable: fmplan creates the output folder a user names (`check_output_dir`),
    never the folders above it (issue 31: `--out /nonexistent/x.npz` created /nonexistent)."""
    parent = path.parent
    if not parent.exists():
        raise ValueError(f"cannot write {path}: folder {parent} does not exist (fmplan creates no parent folders); "
                         "create it first or choose another path")
    if not parent.is_dir():
        raise ValueError(f"cannot write {path}: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"cannot write {path}: folder {parent} is not writable")


def software_tag() -> str:
    """The mark fmplan leaves where a format has room for one (figure metadata, GIF comment): "fmplan <version>"."""
    return f"fmplan {__version__}"


def written_by_fmplan(path: str | os.PathLike) -> bool:
    """Whether the file at path is one that fmplan wrote, recognised by its content (no list of files is kept):

    - a model checkpoint (`train.io.checkpoint.read_checkpoint` reads its header);
    - an `.npz` whose `header` entry (`npz_bytes`) has a format "fmplan.*" (datasets, episodes);
    - for both, only while its content hash (`CONTENT_HASH`) matches: a file edited since is the user's (as a
      sweep.csv edited since sweep.json listed its SHA-256);
    - a JSON object with a format "fmplan.*" or a `provenance` naming fmplan's version (`train.io.provenance`);
    - a TOML starting with the comment line and holding the `[fmplan]` table of `train.cli.config.write_config`;
    - a PNG whose Software text, a PDF, PostScript or SVG whose Creator, a GIF whose comment starts with
      "fmplan" (`atomic_save_figure`, `train.viz.render.write_gif`);
    - any other file whose same-stem `.json` beside it, itself fmplan's, lists the file's SHA-256 under
      "sha256" (sweep.csv in sweep.json).
    Anything unreadable or not recognised is not fmplan's.
    """
    path = Path(path)
    try:
        return path.is_file() and (_marked(path) or _vouched_for(path))
    except Exception:  # noqa: BLE001 - unreadable, truncated or malformed: not ours
        return False


_READ_LIMIT = 256 << 20  # bytes: a larger file of no known binary format is not searched for a mark (not ours)


def _marked(path: Path) -> bool:
    """The file carries fmplan's mark (see `written_by_fmplan`); may raise on a malformed file."""
    from train.io.checkpoint import MAGIC, read_checkpoint  # at call time: the checkpoint writes through this module

    with open(path, "rb") as f:
        head = f.read(16)
    if head.startswith(MAGIC):
        header, payload = read_checkpoint(path)
        return _names_fmplan(header) and content_intact(header, flat_arrays(payload))
    if head.startswith(b"PK\x03\x04"):
        with np.load(path, allow_pickle=False) as npz:
            if "header" not in npz.files:
                return False
            header = json.loads(npz["header"].tobytes().decode("utf-8"))
            return _names_fmplan(header) and content_intact(header, {k: npz[k] for k in npz.files if k != "header"})
    if head.startswith((b"\x89PNG", b"GIF8")):
        with Image.open(path) as im:
            mark = im.info.get("Software" if head.startswith(b"\x89PNG") else "comment", "")
        return (mark.decode("utf-8") if isinstance(mark, bytes) else str(mark)).startswith("fmplan")
    if path.stat().st_size > _READ_LIMIT:
        return False
    data = path.read_bytes()
    if head.startswith(b"%PDF"):
        return b"/Creator (fmplan" in data
    if head.startswith(b"%!PS"):
        return b"%%Creator: fmplan" in data
    return _text_marked(data.decode("utf-8"))


def _text_marked(text: str) -> bool:
    """A JSON, TOML or SVG text carries fmplan's mark (see `written_by_fmplan`); may raise on malformed text."""
    if text.lstrip().startswith("{"):
        return _names_fmplan(json.loads(text))
    if text.startswith("# fmplan "):
        meta = tomllib.loads(text).get(CONFIG_META_KEY)
        return isinstance(meta, dict) and {"command", "version"} <= set(meta)
    return re.search(r"<dc:creator>\s*<cc:Agent>\s*<dc:title>fmplan", text) is not None  # SVG's Creator


def _names_fmplan(doc) -> bool:
    """A JSON document of fmplan's: a format "fmplan.*", or a provenance with fmplan's version."""
    if not isinstance(doc, dict):
        return False
    fmt, prov = doc.get("format"), doc.get("provenance")
    return (isinstance(fmt, str) and fmt.startswith("fmplan.")) or (isinstance(prov, dict) and "fmplan" in prov)


def _vouched_for(path: Path) -> bool:
    """path's SHA-256 is listed under "sha256" in the same-stem `.json` beside it, itself fmplan's."""
    sibling = path.with_suffix(".json")
    if sibling == path or not sibling.is_file() or path.stat().st_size > _READ_LIMIT:
        return False
    doc = json.loads(sibling.read_text("utf-8"))
    listed = doc.get("sha256") if _names_fmplan(doc) else None
    return isinstance(listed, dict) and listed.get(path.name) == hashlib.sha256(path.read_bytes()).hexdigest()


def _output_name(path: str | os.PathLike) -> Path:
    """path as a Path; an empty name (`--out ""`, which Path reads as the working directory) is refused."""
    if not str(path).strip():
        raise ValueError("an empty output name; give a file or folder name")
    return Path(path)


def check_output_file(path: str | os.PathLike, force: bool = False, others: tuple = ()) -> Path:
    """Refuse, before any work, an output file that could not be written at the end, or should not be.

    Refused: an existing folder at path; a path that is one of `others` (the command's inputs and other
    outputs: it would overwrite them); an existing file that fmplan did not write (`written_by_fmplan`)
    unless `force` — one that fmplan wrote is replaced without it; a parent that is a file or not writable.
    Raises ValueError or FileExistsError (exit code 2 in `fmplan`); returns path.
    """
    path = _output_name(path)
    if path.is_dir():
        raise ValueError(f"output {path} is an existing folder; give a file name")
    for other in others:
        if other is not None and path.resolve() == Path(other).resolve():
            raise ValueError(f"output {path} is also {other}, another file of this command; give another name")
    if path.exists() and not force and not written_by_fmplan(path):
        raise FileExistsError(f"{path} exists and was not written by fmplan; refusing to replace it: pass --force "
                              "to replace it, or choose another name")
    _check_parent_writable(path)
    return path


def _unlisted(folder: Path, listed: set[str]) -> list[str]:
    """Paths under folder that fmplan did not write: neither listed, nor our temp files of a listed name,
    nor a folder on the way to a listed file (relative, sorted)."""
    dirs = {p.as_posix() for f in listed for p in Path(f).parents if p != Path(".")}
    out = []
    for p in sorted(folder.rglob("*")):
        rel = p.relative_to(folder).as_posix()
        if rel == MANIFEST_NAME or rel in listed:
            continue
        if p.is_dir() and not p.is_symlink() and rel in dirs:
            continue
        parent = Path(rel).parent
        if p.name.startswith(".") and p.name.endswith(".tmp") and any(
                p.name.startswith(f".{Path(f).name}.") and Path(f).parent == parent for f in listed):
            continue  # a crash's leftover of atomic_write_bytes for one of our files
        out.append(rel)
    return out


def check_output_dir(path: str | os.PathLike, force: bool = False, files: tuple = (), fresh: bool = False) -> Path:
    """Refuse, before any work, an output folder that could not be written at the end.

    files: names the command will write inside, each checked by `check_output_file(path / name, force)`: not an
    existing folder there, nor an existing file fmplan did not write unless `force`. Other files are left alone.
    fresh: the folder is to hold this run's files only (a report): an existing non-empty folder needs `force`,
    and then every file in it must be listed in its manifest (`Manifest`) — the files that a previous fmplan
    run wrote; anything else is named in the refusal and nothing is removed.
    Raises ValueError or FileExistsError (exit code 2 in `fmplan`); returns path.
    """
    path = _output_name(path)
    if path.exists() and not path.is_dir():
        raise FileExistsError(f"output folder {path} is an existing file")
    if not path.exists():
        _check_parent_writable(path)  # the folder itself is made; the one it goes in must exist
        return path
    if not os.access(path, os.W_OK | os.X_OK):
        raise ValueError(f"output folder {path} is not writable")
    for name in files:
        check_output_file(path / name, force)
    if fresh and any(path.iterdir()):
        if not force:
            raise FileExistsError(f"{path} exists and is not empty; pass --force to replace what fmplan wrote there")
        listed = read_manifest(path)
        if listed is None:
            raise FileExistsError(f"{path} has no {MANIFEST_NAME} (it was not written by fmplan, or by an older "
                                  "version); refusing to replace it: remove it by hand or choose another folder")
        other = _unlisted(path, set(listed))
        if other:
            shown = ", ".join(other[:8]) + (f" and {len(other) - 8} more" if len(other) > 8 else "")
            raise FileExistsError(f"{path} holds files fmplan did not write ({shown}); refusing to replace it: "
                                  "move them away or choose another folder")
    return path


def prepare_output_dir(path: str | os.PathLike, force: bool = False) -> Manifest:
    """check_output_dir(path, force, fresh=True), then remove what the previous run's manifest lists (files
    only, then the folders left empty by that) and return a new, not yet entered, `Manifest` of the folder."""
    path = check_output_dir(path, force, fresh=True)
    listed = read_manifest(path) if path.is_dir() else None
    for rel in listed or ():
        f = path / rel
        for tmp in f.parent.glob(f".{f.name}.*.tmp") if f.parent.is_dir() else ():
            tmp.unlink()
        if f.is_file() or f.is_symlink():
            f.unlink()
    for rel in sorted({p.as_posix() for f in listed or () for p in Path(f).parents if p != Path(".")},
                      key=lambda r: -len(Path(r).parts)):
        d = path / rel
        if d.is_dir() and not any(d.iterdir()):
            d.rmdir()
    if listed is not None and (path / MANIFEST_NAME).exists():
        (path / MANIFEST_NAME).unlink()
    path.mkdir(parents=True, exist_ok=True)
    return Manifest(path)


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
    """Write `to_json(obj)` to path atomically. Returns the path. Like `atomic_write_bytes` it replaces what is
    there: a caller that writes a user's path checks it first (`check_output_file`)."""
    return atomic_write_text(path, to_json(obj) + "\n")


_FIGURE_MARKS = {"png": "Software", "pdf": "Creator", "svg": "Creator", "eps": "Creator", "ps": "Creator"}
"""The metadata key of each figure format that holds `software_tag()` (matplotlib's `savefig(metadata=)`)."""


def atomic_save_figure(fig, path: str | os.PathLike, **kwargs) -> Path:
    """Save a matplotlib figure atomically; the format follows the path's suffix (PNG by default). PNG, PDF,
    SVG and PostScript carry `software_tag()` in their metadata, which `written_by_fmplan` reads back."""
    path = Path(path)
    fmt = path.suffix.lstrip(".") or "png"
    if fmt.lower() in _FIGURE_MARKS:
        kwargs["metadata"] = {**(kwargs.get("metadata") or {}), _FIGURE_MARKS[fmt.lower()]: software_tag()}
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, **kwargs)
    return atomic_write_bytes(path, buf.getvalue())


# ------------------------------------------------------------------------------------------------
# Content hashes: a file edited after fmplan wrote it is refused, not read with silently wrong values
# ------------------------------------------------------------------------------------------------
CONTENT_HASH = "content_sha256"
"""The header field of every `.npz` written by `npz_bytes` and of every checkpoint (`train.io.checkpoint`) that
holds `content_hash(header, arrays)`. A file without it was written before fmplan kept one: it loads, with a
warning that it cannot be checked."""

_log = logging.getLogger(__name__)


def canonical_json(doc: Any) -> bytes:
    """The one byte form of a JSON document that content hashes are computed over: keys sorted, no spaces,
    ASCII (NaN would be written as NaN, so a header edited from null to NaN does not hash alike)."""
    return json.dumps(doc, sort_keys=True, separators=(",", ":"), ensure_ascii=True).encode("ascii")


def content_hash(header: dict, arrays: dict[str, np.ndarray]) -> str:
    """SHA-256 (hex) of a file's content: `canonical_json` of the header without its `CONTENT_HASH` field, then
    each array in name order as its name, dtype (little-endian), shape and bytes (C order), each record
    length-prefixed so that no two contents give the same byte stream. arrays: {name: array} ("a/b" names for a
    nested payload: `flat_arrays`)."""
    h = hashlib.sha256()

    def record(data: bytes) -> None:
        h.update(len(data).to_bytes(8, "little"))
        h.update(data)

    record(canonical_json({k: v for k, v in header.items() if k != CONTENT_HASH}))
    for name in sorted(arrays):
        a = np.asarray(arrays[name])
        if a.dtype.byteorder == ">":
            a = a.astype(a.dtype.newbyteorder("<"))
        a = np.ascontiguousarray(a)
        record(canonical_json([name, a.dtype.str, list(a.shape)]))
        record(a.tobytes())
    return h.hexdigest()


def flat_arrays(tree: Any, prefix: str = "") -> dict[str, np.ndarray]:
    """A nested dict of arrays (a checkpoint's payload) as {"a/b/c": array}; lists and tuples by index."""
    if isinstance(tree, dict):
        items = tree.items()
    elif isinstance(tree, (list, tuple)):
        items = enumerate(tree)
    else:
        return {prefix: np.asarray(tree)}
    out: dict[str, np.ndarray] = {}
    for k, v in items:
        out.update(flat_arrays(v, f"{prefix}/{k}" if prefix else str(k)))
    return out


def with_content_hash(header: dict, arrays: dict[str, np.ndarray]) -> dict:
    """header (as strict JSON data: NaN and inf as null, tuples as lists) with its `CONTENT_HASH` field set."""
    doc = _strict({k: v for k, v in header.items() if k != CONTENT_HASH})
    doc[CONTENT_HASH] = content_hash(doc, arrays)
    return doc


def content_intact(header: dict, arrays: dict[str, np.ndarray]) -> bool:
    """Whether header and arrays are those fmplan wrote: their `content_hash` is the header's `CONTENT_HASH`, or the
    header has none (a file from before content hashes, which cannot be checked)."""
    stored = header.get(CONTENT_HASH)
    return stored is None or (isinstance(stored, str) and stored == content_hash(header, arrays))


def check_content_hash(path: str | os.PathLike, header: dict, arrays: dict[str, np.ndarray]) -> None:
    """Refuse a file whose header and arrays are not those fmplan wrote (`content_intact`): a ValueError saying that
    the file was changed. A file without the field (written before fmplan kept content hashes) passes with a
    warning."""
    if header.get(CONTENT_HASH) is None:
        _log.warning("%s: written before fmplan kept content hashes; it cannot be checked for later edits "
                     "(writing it again with this fmplan adds one)", path)
        return
    if not content_intact(header, arrays):
        raise ValueError(f"{path} was changed after fmplan wrote it (content hash mismatch); fmplan does not read "
                         "an edited file, whose values it cannot trust: write it again with fmplan (or restore the "
                         "original)")


def npz_bytes(arrays: dict[str, np.ndarray], header: dict[str, Any]) -> bytes:
    """An `.npz` archive of `arrays` plus `header` as a strict JSON entry named `header`, which carries the
    content hash of both (`CONTENT_HASH`, `content_hash`; `read_npz` checks it)."""
    buf = io.BytesIO()
    payload = {k: np.asarray(v) for k, v in arrays.items()}
    if "header" in payload:
        raise ValueError("an array may not be named 'header' (the name of the JSON header entry)")
    objects = [k for k, v in payload.items() if v.dtype.kind == "O"]
    if objects:
        raise ValueError(f"arrays {objects} hold Python objects, which fmplan never writes (they would be pickled)")
    doc = with_content_hash(header, payload)
    payload["header"] = np.frombuffer(json.dumps(doc, sort_keys=True, allow_nan=False).encode("utf-8"), np.uint8)
    np.savez(buf, **payload)
    return buf.getvalue()


def check_input_file(path: str | os.PathLike, what: str) -> Path:
    """`path` as a Path to an existing, readable file that a command reads as `what` ("a model checkpoint"):
    FileNotFoundError where nothing is there, ValueError for a folder, another kind of entry or a file this
    user may not read, each naming the path; an empty name (which Path reads as the working directory) too."""
    if not str(path).strip():
        raise ValueError(f"an empty file name, not {what}")
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{path} is a folder, not {what}")
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    if not path.is_file():
        raise ValueError(f"{path} is not a regular file ({what} expected)")
    if not os.access(path, os.R_OK):
        raise ValueError(f"{path} is not readable (permissions)")
    return path


def _kind_of_file(path: Path) -> str | None:
    """What fmplan file another reader's file is, by its first bytes (for a message): a checkpoint or an .npz."""
    with open(path, "rb") as f:
        head = f.read(16)
    if head.startswith(b"FMPLAN-MODEL\n"):
        return "a model checkpoint (from fmplan train)"
    return None


def read_npz(path: str | os.PathLike, expected_format: str, max_version: int,
             what: str | None = None) -> tuple[dict[str, np.ndarray], dict]:
    """Read an fmplan `.npz` file: its arrays and JSON header, refusing foreign, broken or newer files, a folder,
    and anything that is not a zip archive (never unpickled). what: the file's kind in messages ("an episode
    file"; default: the format's name)."""
    what = what or f"a {expected_format} file"
    path = check_input_file(path, what)
    with open(path, "rb") as f:
        is_zip = f.read(4) == b"PK\x03\x04"
    if not is_zip:
        kind = _kind_of_file(path)
        raise ValueError(f"{path}: not {what}" + (f": it is {kind}" if kind else ": truncated or not an .npz archive"))
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as err:
        # numpy's ValueError for object arrays advises unpickling: not passed on
        reason = "it holds Python objects, which fmplan never reads" if "pickle" in str(err) else str(err)
        raise ValueError(f"{path}: not {what}: truncated or not an .npz archive fmplan reads ({reason})") from None
    if "header" not in arrays:
        raise ValueError(f"{path}: not an fmplan file (no header entry)")
    try:
        header = json.loads(arrays.pop("header").tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: corrupt header: {err}") from None
    if not isinstance(header, dict) or header.get("format") != expected_format:
        found = header.get("format") if isinstance(header, dict) else type(header).__name__
        raise ValueError(f"{path}: not {what} (its format is {found!r}, not {expected_format!r})")
    version = header.get("version")
    if not isinstance(version, int) or version < 1 or version > max_version:
        raise ValueError(f"{path}: {expected_format} version {version!r} is not supported (this fmplan reads <= {max_version})")
    check_content_hash(path, header, arrays)
    return arrays, header


def save_dataset(path: str | os.PathLike, ds, meta: dict[str, Any] | None = None, force: bool = False) -> Path:
    """Save a `dynamics.data.Dataset` with a JSON header (`meta`: config, lesions, seed, ...; JSON-able).

    An existing file at path is replaced only when fmplan wrote it, or with `force` (`check_output_file`).
    """
    check_output_file(path, force)

    if not isinstance(ds, Dataset):
        raise ValueError(f"ds must be a dynamics.data.Dataset (sims.push.Dataset), got {type(ds).__name__}")
    arrays = {k: np.asarray(getattr(ds, k), np.float32) for k in Dataset._fields}
    _check_dataset_arrays(arrays, str(path))
    header = {"format": DATASET_FORMAT, "version": DATASET_VERSION, "n": int(arrays["x"].shape[0]), "meta": meta or {}}
    return atomic_write_bytes(path, npz_bytes(arrays, header))


def load_dataset(path: str | os.PathLike):
    """Load a dataset saved by `save_dataset` -> (dynamics.data.Dataset, meta); imports no simulator."""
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
