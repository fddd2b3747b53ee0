"""`fmplan heatmap`: a trained model's uncertainty over the push table, as a heat map (thesis Fig. 3.4)."""

from __future__ import annotations

from dataclasses import dataclass, field

from train.cli.commands import add_force_flag

HELP = "draw a trained forward model's uncertainty over the table as a heat map (PNG)"


@dataclass(frozen=True)
class HeatmapRun:
    """What `fmplan heatmap` draws."""

    model: str | None = field(default=None, metadata={"help": "checkpoint from `fmplan train`; required", "path": True})
    data: str | None = field(default=None, metadata={"help": "dataset (.npz) whose pushes are drawn over the map",
                                                      "path": True})
    kind: str = field(default="total", metadata={"help": "predictive σ* (total) or epistemic σ"})
    grid: int = field(default=50, metadata={"help": "cells per table side, >= 1 (a grid whose map would need more "
                                                    "than half the machine's memory is refused)"})
    lesion: tuple[str, ...] = field(default=(), metadata={
        "help": "lesion to outline (m; none given: those of the data)", "metavar": "circle:cx,cy,r|rect:x0,y0,x1,y1"})

    def __post_init__(self):
        from dynamics.checks import check_choice, check_int
        from sims.push import parse_region

        object.__setattr__(self, "grid", check_int("grid", self.grid, 1))
        check_choice("kind", self.kind, KINDS)
        for spec in self.lesion:
            parse_region(spec)


KINDS = ("total", "epistemic")


def schema():
    from train.cli.config import Part, Schema

    return Schema("heatmap", [Part("", HeatmapRun())], choices={"kind": KINDS})


def add_arguments(p) -> None:
    schema().add_arguments(p)
    p.add_argument("--out", default="map.png", help="image to write")
    add_force_flag(p, "--out and its .config.toml beside it")


def run(args) -> int:
    from train.cli.config import config_path
    from train.io.data import check_output_file

    check_output_file(args.out, args.force, others=(args.model, args.data))
    check_output_file(config_path(args.out, folder=False), args.force, others=(args.out, args.model, args.data))
    from train.cli.config import build

    opts = build(HeatmapRun(), args.config_values)  # every field's range, before the model is read
    if not args.model:
        raise ValueError("give the model: --model CHECKPOINT (from `fmplan train`)")
    from sims.push import PushConfig, parse_region, region_from_json
    from train.io.checkpoint import load_model, read_header
    from train.viz.report import lesion_contrast, plot_uncertainty_map, sigma_name, uncertainty_map

    header = read_header(args.model)
    model, params = load_model(args.model)
    data, data_meta = None, header.get("meta", {}).get("data_meta", {})
    if args.data:
        from train.io.data import load_dataset

        data, data_meta = load_dataset(args.data)
    if args.lesion:
        lesions = tuple(parse_region(s) for s in args.lesion)
    else:
        lesions = tuple(region_from_json(r) for r in data_meta.get("lesions", []))
    config = PushConfig.from_json(data_meta["config"]) if "config" in data_meta else PushConfig()
    umap = uncertainty_map(model.bind(params), grid=(args.grid, args.grid), table_size=config.table_size)
    title = f"{header['kind']}: {sigma_name(args.kind)}"
    plot_uncertainty_map(umap, args.out, args.kind, data=data, lesions=lesions, config=config, title=title)
    line = (f"heat map ({args.kind}) -> {args.out}; mean {sigma_name('total')}: {umap.total.mean():.4g}, "
            f"{sigma_name('epistemic')}: {umap.epistemic.mean():.4g}")
    if lesions:
        try:
            c = lesion_contrast(umap, lesions, "epistemic")
            line += f"; {sigma_name('epistemic')} inside/outside lesions {c['inside']:.4g}/{c['outside']:.4g} = " \
                    f"{c['ratio']:.2f}"
        except ValueError:
            pass
    print(line)
    from train.cli.config import write_config

    write_config(config_path(args.out, folder=False), schema(), [opts])
    return 0
