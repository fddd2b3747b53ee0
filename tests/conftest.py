"""Suite-wide collection order: the longest test files first.

`pytest -n auto --dist loadfile` hands each worker whole files in collection order. Alphabetical order
left a long file (test_two_link_experiment.py) to the end, with the other worker idle; starting the
longest files first (longest-processing-time scheduling) shortens the wall time. Order within a file is
kept, and files not listed keep their alphabetical order after the listed ones. The list is a hint from
`pytest --durations=0` (seconds summed per file on 2 cores), not a contract: a stale entry only costs time.
"""

from __future__ import annotations

LONGEST_FIRST = (
    "test_notebooks.py", "test_demo.py", "test_emdn.py", "test_sweep.py", "test_two_link_experiment.py",
    "test_impedance.py", "test_sweep_distributed.py", "test_gradients.py", "test_push_experiments.py",
    "test_planners.py", "test_benchmarks.py", "test_report.py", "test_push.py", "test_arm.py",
    "test_push_contact.py",
)


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: a file's own order is kept
