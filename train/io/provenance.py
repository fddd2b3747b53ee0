"""Where a result came from: versions, the JAX backend and devices, the git commit, the seed, the command line.

`provenance(seed)` is the one helper every result writer of fmplan calls (experiments, sweeps, the demo's
results.json, benchmarks); its dict is plain JSON. The versions are read from the installed packages'
metadata, so that it imports no simulator.
"""

from __future__ import annotations

import datetime as _dt
import os
import platform
import subprocess
import sys
from functools import lru_cache
from importlib import metadata
from pathlib import Path
from typing import Any

from dynamics._version import __version__

PACKAGES = ("jax", "jaxlib", "flax", "optax", "mujoco", "mujoco-mjx", "numpy")
_COMMAND: list[str] | None = None


def set_command(argv: list[str] | None) -> None:
    """Record the command line of this run (`train.cli.main` calls it; default: sys.argv)."""
    global _COMMAND
    _COMMAND = None if argv is None else [str(a) for a in argv]


def command_line() -> list[str]:
    return list(_COMMAND) if _COMMAND is not None else list(sys.argv)


@lru_cache(maxsize=None)
def versions() -> dict[str, str | None]:
    """{package: version or None} of fmplan and its main dependencies (from package metadata)."""
    out: dict[str, str | None] = {"fmplan": __version__, "python": platform.python_version()}
    for pkg in PACKAGES:
        try:
            out[pkg.replace("-", "_")] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg.replace("-", "_")] = None
    return out


def _git(root: Path, *cmd: str) -> str | None:
    env = dict(os.environ, GIT_OPTIONAL_LOCKS="0", LC_ALL="C")  # read-only: never take the index lock
    try:
        out = subprocess.run(["git", "-C", str(root), *cmd], capture_output=True, text=True, timeout=5, env=env)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout if out.returncode == 0 else None


def git_state(root: str | Path | None = None) -> dict[str, Any]:
    """{"git_commit": HEAD or None, "git_dirty": tracked files changed or None} of fmplan's own checkout (the
    folder above this package, only when it is a git work tree: an installed wheel has none)."""
    root = Path(root) if root is not None else Path(__file__).resolve().parents[2]
    if not (root / ".git").exists():
        return {"git_commit": None, "git_dirty": None}
    head = _git(root, "rev-parse", "HEAD")
    status = _git(root, "status", "--porcelain", "--untracked-files=no") if head else None
    return {"git_commit": head.strip() if head else None, "git_dirty": bool(status.strip()) if status is not None else None}


def device_info() -> dict[str, Any]:
    """The JAX backend and its devices ("cpu", ["cpu:0 cpu"]; a GPU run names its cards)."""
    import jax  # here, not at the top: the CLI's entry point loads this module, and `fmplan --help` loads no JAX

    devices = jax.devices()
    return {"backend": jax.default_backend(),
            "devices": [f"{d.platform}:{d.id} {getattr(d, 'device_kind', '')}".strip() for d in devices],
            "process_count": jax.process_count()}


def provenance(seed: int | None = None, argv: list[str] | None = None) -> dict[str, Any]:
    """The provenance of a result: fmplan, JAX, MuJoCo (and other) versions, the JAX backend and devices, the
    git commit of fmplan's checkout (None outside one) and whether it had uncommitted changes, the seed, the
    command line (`argv`, default the one `fmplan` ran or sys.argv) and the UTC date. Plain JSON."""
    return {
        **versions(),
        **device_info(),
        **git_state(),
        "seed": seed,
        "command": list(argv) if argv is not None else command_line(),
        "platform": platform.platform(),
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    }
