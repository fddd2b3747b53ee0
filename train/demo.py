"""`fmplan demo`: the main job on embedded defaults, from data to a report folder.

Each stage calls the same library functions a user would, so every number in the report is real.
"""

from __future__ import annotations

import shutil
import time
from dataclasses import dataclass
from pathlib import Path

from train.report_doc import ReportDoc, Section


@dataclass(frozen=True)
class DemoSizes:
    pushes: int = 2500
    seed: int = 0

    @classmethod
    def quick(cls) -> "DemoSizes":
        return cls(pushes=500)


def prepare_folder(out: str | Path, force: bool) -> Path:
    out = Path(out)
    if out.exists():
        if not force:
            raise FileExistsError(f"{out} exists; pass --force to replace it")
        if not (out / "results.json").exists() and any(out.iterdir()):
            raise FileExistsError(f"{out} exists and is not an fmplan report folder; refusing to replace it")
        shutil.rmtree(out)
    out.mkdir(parents=True)
    return out


def stage_data(doc: ReportDoc, folder: Path, sizes: DemoSizes):
    import jax

    from sims.push import Circle, PushConfig, PushWorld, collect
    from train.data import save_dataset
    from train.plots import plot_dataset

    config = PushConfig(holes=(Circle((5.0, 5.0), 0.6),))
    lesions = (Circle((5.0, 5.0), 1.5),)
    world = PushWorld(config)
    t0 = time.perf_counter()
    ds = jax.block_until_ready(collect(world, jax.random.PRNGKey(sizes.seed), sizes.pushes, lesions))
    seconds = time.perf_counter() - t0
    save_dataset(folder / "data.npz", ds, {"config": config.to_json(), "lesions": [r.to_json() for r in lesions],
                                           "seed": sizes.seed})
    plot_dataset(ds, config, lesions, folder / "data.png")
    import numpy as np

    travel = np.linalg.norm(np.asarray(ds.x_next[:, :2] - ds.x[:, :2]), axis=-1)
    doc.results["data"] = {"pushes": sizes.pushes, "collect_s": seconds, "travel_mean_m": float(travel.mean()),
                           "travel_min_m": float(travel.min()), "travel_max_m": float(travel.max()),
                           "lesion": lesions[0].to_json(), "hole": config.holes[0].to_json()}
    sec = doc.add(Section("Lesioned push data",
                          f"{sizes.pushes} random pushes of a 0.2 kg box (1 N for 1 s) in the MJX push world, none "
                          "starting inside the lesion; a hole sits inside the lesion."))
    r = doc.results["data"]
    sec.tables.append((["pushes", "collect s (incl. compile)", "travel mean m", "min m", "max m"],
                       [[r["pushes"], r["collect_s"], r["travel_mean_m"], r["travel_min_m"], r["travel_max_m"]]]))
    sec.figures.append(("data.png", "start -> end of each push; lesion grey, hole black"))
    return world, ds, lesions


def run_demo(out: str | Path = "fmplan-report", quick: bool = False, force: bool = False) -> Path:
    from tqdm.auto import tqdm

    sizes = DemoSizes.quick() if quick else DemoSizes()
    folder = prepare_folder(out, force)
    doc = ReportDoc("fmplan demo")
    doc.results["quick"] = quick
    stages = [("collect lesioned push data", lambda: stage_data(doc, folder, sizes))]
    t0 = time.perf_counter()
    with tqdm(stages, desc="fmplan demo", unit="stage") as bar:
        for name, fn in bar:
            bar.set_postfix_str(name)
            fn()
    doc.results["wall_s"] = time.perf_counter() - t0
    return doc.write(folder)
