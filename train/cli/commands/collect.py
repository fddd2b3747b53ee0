"""`fmplan collect`: random pushes in the MJX push world, with lesions, saved as a dataset file."""

from __future__ import annotations

from dataclasses import dataclass, field

from train.cli.commands import add_force_flag

HELP = "collect random-push data in the MJX push world (with lesions) and save it as .npz"


@dataclass(frozen=True)
class CollectRun:
    """What `fmplan collect` collects in the world (`--world.*`: `sims.push.PushConfig`)."""

    n: int = field(default=2500, metadata={"help": "number of pushes (2500, as the thesis), >= 1; one that the "
                                                   "machine's memory cannot simulate at once is refused"})
    lesion: tuple[str, ...] = field(default=(), metadata={
        "help": "region left out of the data (m), as every lesion", "metavar": "circle:cx,cy,r|rect:x0,y0,x1,y1"})
    seed: int = 0

    def __post_init__(self):
        from dynamics.checks import check_int, check_seed
        from sims.push import parse_region

        object.__setattr__(self, "n", check_int("n", self.n, 1))
        object.__setattr__(self, "seed", check_seed("seed", self.seed))
        for spec in self.lesion:
            parse_region(spec)

    def lesions(self):
        from sims.push import parse_region

        return tuple(parse_region(s) for s in self.lesion)


def schema():
    from sims.push import PushConfig
    from train.cli.config import Part, Schema

    return Schema("collect", [Part("", CollectRun()), Part("world", PushConfig())],
                  aliases={"--hole": "world.holes", "--slippery": "world.regions", "--friction": "world.friction"})


def add_arguments(p) -> None:
    schema().add_arguments(p)
    p.add_argument("--out", default="data.npz", help="dataset file to write (.npz)")
    p.add_argument("--plot", default=None, metavar="PNG", help="also draw start->end arrows to this PNG")
    add_force_flag(p, "--out, its .config.toml beside it and --plot")


def run(args) -> int:
    from train.cli.config import config_path
    from train.io.data import check_output_file

    check_output_file(args.out, args.force)
    check_output_file(config_path(args.out, folder=False), args.force, others=(args.out,))
    if args.plot:
        check_output_file(args.plot, args.force, others=(args.out, config_path(args.out, folder=False)))
        _check_figure_format(args.plot)

    import jax

    from sims.push import PushConfig, PushWorld, check_collectable, collect
    from train.cli.config import build, config_path, write_config
    from train.io.data import save_dataset
    from train.logs import stage
    from train.io.provenance import provenance

    opts = build(CollectRun(), args.config_values)
    config = build(PushConfig(), args.config_values, "world")
    lesions = opts.lesions()
    check_collectable(config)  # before the world is built
    world = PushWorld(config)
    with stage(f"collect {opts.n} random pushes (one vmapped MJX call, compilation included)", "train.cli.commands"):
        ds = collect(world, jax.random.PRNGKey(opts.seed), opts.n, lesions)
        jax.block_until_ready(ds)
    meta = {"config": config.to_json(), "lesions": [r.to_json() for r in lesions], "seed": opts.seed,
            "provenance": provenance(opts.seed)}
    save_dataset(args.out, ds, meta, force=args.force)
    write_config(config_path(args.out, folder=False), schema(), [opts, config])
    print(f"collected {opts.n} pushes -> {args.out} (config: {config_path(args.out, folder=False)})")
    if args.plot:
        from train.viz.plots import plot_dataset

        plot_dataset(ds, config, lesions, args.plot)
        print(f"plot -> {args.plot}")
    return 0


def _check_figure_format(path) -> None:
    """Refuse, before the work, a --plot whose extension matplotlib cannot write (issue 31: `--plot p.xyz` was
    refused after the data were written)."""
    from pathlib import Path

    from matplotlib.figure import Figure

    formats = Figure().canvas.get_supported_filetypes()
    suffix = Path(path).suffix.lstrip(".").lower()
    if suffix not in formats:
        what = f".{suffix} files" if suffix else "a file without an extension"
        raise ValueError(f"--plot {path}: matplotlib cannot write {what}; use one of {', '.join(sorted(formats))}")
