"""Suite-wide collection order: the longest test files first.

`pytest -n auto --dist loadfile` hands each worker whole files in collection order. Alphabetical order
left a long file (test_two_link_experiment.py) to the end, with the other worker idle; starting the
longest files first (longest-processing-time scheduling) shortens the wall time. Order within a file is
kept, and files not listed keep their alphabetical order after the listed ones. The list is a hint from
`pytest --durations=60` (seconds summed per file on 2 cores; refreshed 2026-12-25, second session: test_emdn.py
is the longest), not a contract: a stale entry only costs time.

Compilation: the run shares one persistent XLA compilation cache (JAX's own, `JAX_COMPILATION_CACHE_DIR`) in a
fresh temporary folder that is removed at the end, so a program that several tests, workers or subprocesses
(notebook kernels, CLI runs) build through different Python paths compiles once. Compilation is about 57 % of
the suite's CPU time; the cache took the suite from 939 to 814 s on 2 cores. A cache folder already set in the
environment is used and left alone.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile

import pytest

_CACHE_FOLDER = pytest.StashKey[str]()

LONGEST_FIRST = (
    "test_emdn.py", "test_notebooks.py", "test_demo.py", "test_loop.py", "test_gradients.py",
    "test_two_link_experiment.py", "test_impedance_switch.py", "test_model_zoo.py", "test_sweep.py",
    "test_impedance.py", "test_sweep_distributed.py", "test_cli_help.py", "test_push.py", "test_planners.py",
    "test_bad_inputs.py", "test_cli_safety.py", "test_checkpoint.py", "test_igmm_bank.py", "test_push_experiments.py",
    "test_arm.py", "test_benchmarks.py", "test_report.py", "test_gp.py", "test_tasks.py", "test_mjx_world.py",
    "test_mppi.py", "test_push_contact.py", "test_cli_config.py",
)


def pytest_configure(config):
    """Set up the run's compilation cache, once, in the controlling process (before xdist starts its workers,
    which inherit the environment, as do subprocesses)."""
    if "PYTEST_XDIST_WORKER" in os.environ or os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return
    folder = tempfile.mkdtemp(prefix="fmplan-test-xla-cache-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = folder
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.2")  # JAX's default 1 s skips many
    config.stash[_CACHE_FOLDER] = folder
    if "jax" in sys.modules:  # imported already (by a plugin): it read its settings at import
        import jax

        jax.config.update("jax_compilation_cache_dir", folder)
        jax.config.update("jax_persistent_cache_min_compile_time_secs",
                          float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))


def pytest_unconfigure(config):
    folder = config.stash.get(_CACHE_FOLDER, None)
    if folder:
        shutil.rmtree(folder, ignore_errors=True)


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: a file's own order is kept
