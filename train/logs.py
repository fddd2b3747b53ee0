"""fmplan's log lines and progress bars.

Every module of `train/` logs to `logging.getLogger(__name__)`, under the "train" logger; the `fmplan` CLI
calls `configure` (INFO to stderr by default, `-q` WARNING, `-v` DEBUG); a library user configures
`logging` as usual. `stage` writes a start and an end line with the elapsed time round a long step;
`progress` is a tqdm bar that `-q` (and a stderr that is not a terminal) turns off. Results tables stay on
stdout; log lines and bars go to stderr, through `tqdm.write` so that a line never breaks a bar.
"""

from __future__ import annotations

import contextlib
import logging
import sys
import time
from typing import Any, Iterable, Iterator

LOGGERS = ("fmplan", "train")
_FORMATS = {logging.DEBUG: "%(asctime)s %(levelname)-7s %(name)s: %(message)s",
            logging.INFO: "%(asctime)s %(message)s", logging.WARNING: "%(asctime)s %(levelname)s: %(message)s"}


class _Formatter(logging.Formatter):
    """Time and message; the level's name for warnings and errors; with -v every record's level and logger."""

    def __init__(self, verbose: bool):
        super().__init__(datefmt="%H:%M:%S")
        self.verbose = verbose

    def usesTime(self) -> bool:
        return True

    def formatMessage(self, record: logging.LogRecord) -> str:
        fmt = _FORMATS[logging.DEBUG if self.verbose else logging.WARNING if record.levelno >= logging.WARNING
                       else logging.INFO]
        return fmt % record.__dict__


class _Handler(logging.Handler):
    """To the current sys.stderr (pytest swaps it), via tqdm.write so that open bars are redrawn below."""

    _fmplan = True

    def emit(self, record: logging.LogRecord) -> None:
        try:
            msg = self.format(record)
            from tqdm import tqdm

            tqdm.write(msg, file=sys.stderr)
        except Exception:  # noqa: BLE001 - logging must never raise
            self.handleError(record)


def level_of(verbosity: int) -> int:
    """-1 (quiet) -> WARNING, 0 -> INFO, >= 1 (verbose) -> DEBUG."""
    return logging.DEBUG if verbosity > 0 else logging.WARNING if verbosity < 0 else logging.INFO


def configure(verbosity: int = 0) -> int:
    """Log fmplan's lines ("fmplan" and "train" loggers) to stderr at the level of `verbosity`; idempotent.
    Records still propagate to the root logger (a user's handlers and pytest's caplog see them)."""
    level = level_of(verbosity)
    root = logging.getLogger()
    if not any(getattr(h, "_fmplan", False) for h in root.handlers):
        # other libraries' warnings, as Python's last-resort handler would print them; and a handler on the root
        # keeps a library's module-level `logging.debug()` (MJX's) from calling basicConfig, which would print
        # every fmplan line a second time
        other = _Handler(logging.WARNING)
        other.addFilter(lambda r: not any(r.name == n or r.name.startswith(n + ".") for n in LOGGERS))
        other.setFormatter(_Formatter(verbose=False))
        root.addHandler(other)
    for name in LOGGERS:
        logger = logging.getLogger(name)
        logger.setLevel(level)
        handler = next((h for h in logger.handlers if getattr(h, "_fmplan", False)), None)
        if handler is None:
            handler = _Handler()
            logger.addHandler(handler)
        handler.setFormatter(_Formatter(verbose=level <= logging.DEBUG))
    return level


def _logger(logger: logging.Logger | str | None) -> logging.Logger:
    if isinstance(logger, logging.Logger):
        return logger
    return logging.getLogger(logger or "train")


@contextlib.contextmanager
def stage(name: str, logger: logging.Logger | str | None = None) -> Iterator[dict[str, Any]]:
    """`with stage("fit E-MDN") as info:` logs "fit E-MDN ..." and, at the end, "fit E-MDN: 12.3 s" followed
    by whatever the body put into `info` ({"epochs": 400} -> ", epochs 400"); a failure is logged too."""
    log = _logger(logger)
    log.info("%s ...", name)
    info: dict[str, Any] = {}
    t0 = time.perf_counter()
    try:
        yield info
    except BaseException as err:
        log.warning("%s: failed after %.1f s (%s)", name, time.perf_counter() - t0, type(err).__name__)
        raise
    extra = "".join(f", {k} {v}" for k, v in info.items())
    log.info("%s: %.1f s%s", name, time.perf_counter() - t0, extra)


def bars_enabled(logger: logging.Logger | str | None = None) -> bool:
    """False when info lines are off (-q): progress bars are then off too."""
    return _logger(logger).isEnabledFor(logging.INFO)


def progress(iterable: Iterable | None = None, *, desc: str, total: int | None = None, unit: str = "it",
             logger: logging.Logger | str | None = None):
    """A tqdm bar over `iterable` (or a manual one with `total`), off with -q and where stderr is no terminal."""
    from tqdm.auto import tqdm

    return tqdm(iterable, desc=desc, total=total, unit=unit, leave=False,
                disable=None if bars_enabled(logger) else True, file=sys.stderr)
