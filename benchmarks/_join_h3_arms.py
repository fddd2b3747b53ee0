#!/usr/bin/env python3
"""Aid (not a benchmark), used once for results/cpu/h3_contact.json: join the GP's Algorithm 2 arm (a second
run, h3_contact(models=("gp",), algorithms=(2,))) to the first run's h3_contact.json, with the GP's comparison (`train.experiments.push.contact_comparison`).

    python benchmarks/_join_h3_arms.py FIRST.json SECOND.json OUT.json
"""
import json
import sys
from pathlib import Path

# Run as a script, this folder would head sys.path and shadow packages of the same name.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]

from train.experiments.push import contact_comparison  # noqa: E402

first, second, out = sys.argv[1:4]
a = json.load(open(first)); b = json.load(open(second))
# the CLI run wrote the preset's planner settings into setup.planner_settings, the second (Python) run left None:
# the planner each ran ("planner") is compared instead
strip = lambda s: {k: v for k, v in s.items() if k != "planner_settings"}  # noqa: E731
assert strip(a["setup"]) == strip(b["setup"]) and a["early_stop"] == b["early_stop"] and a["planner"] == b["planner"]
assert a["contact_world"] == b["contact_world"] and a["n_data"] == b["n_data"]
assert a["task"] == b["task"], "different task"
a["arms"]["gp_algorithm_2"] = b["arms"]["gp_algorithm_2"]
a["comparison"]["gp"] = contact_comparison(a["arms"]["gp_algorithm_1"], a["arms"]["gp_algorithm_2"])
a["uncertainty_map_s"]["gp"] = b["uncertainty_map_s"]["gp"]
a["provenance_gp_algorithm_2"] = b["provenance"]
a["models_gp_algorithm_2_run"] = b["models"]
a["complete"] = True
a["joined_note"] = ("gp_algorithm_2 comes from a second run of the same setup and keys (provenance_gp_algorithm_2: "
                    "h3_contact(models=('gp',), algorithms=(2,))), its H2 data and GP refitted from the same key; "
                    "the first run was stopped during that arm. No GP figure or shown episode (they need both arms "
                    "of one run).")
json.dump(a, open(out, "w"), indent=1, allow_nan=False)
print(json.dumps(a["comparison"], indent=1))
for k in ("gp_algorithm_1", "gp_algorithm_2"):
    s = a["arms"][k]; print(k, s["success_rate"], s["steps_mean"], s.get("steps_success_ci95"), s["iterations_mean"],
                            s.get("episode_iterations_mean_ci95"), s["iterations_median"], s["capped_rate"],
                            s["iterations_histogram"], s["latency_per_push_s"])
