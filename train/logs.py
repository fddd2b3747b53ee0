"""fmplan's log lines and progress bars.

Every module of `train/` logs to `logging.getLogger(__name__)`, under the "train" logger; the `fmplan` CLI
calls `configure` (INFO to stderr by default, `-q` WARNING, `-v` DEBUG); a library user configures
`logging` as usual. `stage` writes a start and an end line with the elapsed time round a long step;
`progress` shows a long loop's progress: a tqdm bar on a terminal; where stderr is no terminal (a CI log, a
file) a few plain log lines instead (the start, every 10 %, the end: `ProgressLines`), as a bar's hundreds of
`\r` redraws would fill a log; nothing with `-q`. Results tables stay on stdout; log lines and bars go to
stderr, through `tqdm.write` so that a line never breaks a bar.
"""

from __future__ import annotations

import contextlib
import logging
import sys
import time
from typing import Any, Iterable, Iterator

from tqdm.auto import tqdm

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


def interactive(stream=None) -> bool:
    """True where a bar can redraw itself: `stream` (default sys.stderr) is a terminal, or a Jupyter kernel runs."""
    stream = sys.stderr if stream is None else stream
    try:
        if stream.isatty():
            return True
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        pass
    return "ipykernel" in sys.modules


class ProgressLines:
    """A progress report for a log: `desc: 0/total unit` at the start, a line each time another 10 % of `total`
    is done, and `desc: done, n/total unit in s` at `close` ("stopped" where an exception ends a `with`), each an
    INFO line of `logger` (so `-q` silences them). The part of tqdm's interface fmplan uses: iteration, `update`,
    `set_postfix`, `set_postfix_str`, `close`, and `with`."""

    STEPS = 10  # lines at 10 %, 20 %, ... 90 % (and the start and the end)

    def __init__(self, iterable: Iterable | None, desc: str, total: int | None, unit: str, logger):
        self.iterable, self.desc, self.unit, self.log = iterable, desc, unit, _logger(logger)
        if total is None and iterable is not None and hasattr(iterable, "__len__"):
            total = len(iterable)
        self.total, self.n, self.postfix, self.closed = total, 0, "", False
        self._reported = 0  # tenths already reported
        self._t0 = time.perf_counter()
        self.log.info("%s: 0%s %s", desc, f"/{total}" if total else "", unit)

    def __iter__(self):
        for item in self.iterable if self.iterable is not None else ():
            yield item
            self.update(1)
        self.close()

    def __enter__(self):
        return self

    def __exit__(self, exc_type, *exc) -> None:
        self.close(stopped=exc_type is not None)

    def set_postfix(self, **values) -> None:
        self.postfix = ", ".join(f"{k} {v}" for k, v in values.items())

    def set_postfix_str(self, text: str) -> None:
        self.postfix = str(text)

    def _tail(self) -> str:
        return f", {self.postfix}" if self.postfix else ""

    def update(self, n: int = 1) -> None:
        self.n += n
        if not self.total or self.n >= self.total:  # the end: `close`'s line
            return
        tenths = min(self.STEPS - 1, self.n * self.STEPS // self.total)
        if tenths > self._reported:
            self._reported = tenths
            self.log.info("%s: %d/%d %s (%d %%), %.1f s%s", self.desc, self.n, self.total, self.unit,
                          100 * self.n // self.total, time.perf_counter() - self._t0, self._tail())

    def close(self, stopped: bool = False) -> None:
        """The end line (once): "done", or "stopped" where an exception leaves the `with` block."""
        if not self.closed:
            self.closed = True
            self.log.info("%s: %s, %d%s %s in %.1f s%s", self.desc, "stopped" if stopped else "done", self.n,
                          f"/{self.total}" if self.total else "", self.unit, time.perf_counter() - self._t0, self._tail())


def progress(iterable: Iterable | None = None, *, desc: str, total: int | None = None, unit: str = "it",
             logger: logging.Logger | str | None = None, enabled: bool | None = None):
    """The one rule for showing a loop's progress: a tqdm bar over `iterable` (or a manual one with `total`) where
    stderr is a terminal (`interactive`); off one, `ProgressLines` (the start, every 10 %, the end) through
    `logger`. enabled: the caller's switch (a fit's `progress`); None: on while `logger` logs info (not -q).
    Off, it is tqdm's no-op bar (same interface)."""
    on = bars_enabled(logger) if enabled is None else bool(enabled)
    if on and not interactive():
        return ProgressLines(iterable, desc, total, unit, logger)
    return tqdm(iterable, desc=desc, total=total, unit=unit, leave=False, disable=not on, file=sys.stderr)
