"""`fmplan collect`: random pushes in the MJX push world, with lesions, saved as a dataset file."""

from __future__ import annotations

HELP = "collect random-push data in the MJX push world (with lesions) and save it as .npz"


def add_arguments(p) -> None:
    p.add_argument("--n", type=int, default=2500, help="number of pushes (default 2500, as the thesis)")
    p.add_argument("--lesion", action="append", default=[], metavar="SPEC",
                   help="region left out of the data: circle:cx,cy,r or rect:x0,y0,x1,y1 (repeatable)")
    p.add_argument("--hole", action="append", default=[], metavar="SPEC", help="a hole in the world (repeatable)")
    p.add_argument("--slippery", action="append", default=[], metavar="SPEC",
                   help="a slippery patch (friction 0.40) in the world (repeatable)")
    p.add_argument("--friction", type=float, default=None, help="table friction coefficient (default 0.48)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="data.npz", help="dataset file to write (.npz)")
    p.add_argument("--plot", default=None, metavar="PNG", help="also draw start->end arrows to this PNG")


def run(args) -> int:
    from train.data import check_output_file

    check_output_file(args.out)
    if args.plot:
        check_output_file(args.plot, others=(args.out,))

    import time

    import jax

    from sims.push import SLIPPERY_FRICTION, Patch, PushConfig, PushWorld, collect, parse_region
    from train.data import save_dataset

    lesions = tuple(parse_region(s) for s in args.lesion)
    changes = dict(holes=tuple(parse_region(s) for s in args.hole),
                   regions=tuple(Patch(parse_region(s), SLIPPERY_FRICTION) for s in args.slippery))
    if args.friction is not None:
        changes["friction"] = args.friction
    config = PushConfig(**changes)
    world = PushWorld(config)
    t0 = time.perf_counter()
    ds = collect(world, jax.random.PRNGKey(args.seed), args.n, lesions)
    jax.block_until_ready(ds)
    seconds = time.perf_counter() - t0
    meta = {"config": config.to_json(), "lesions": [r.to_json() for r in lesions], "seed": args.seed}
    save_dataset(args.out, ds, meta)
    print(f"collected {args.n} pushes in {seconds:.1f} s (including compilation) -> {args.out}")
    if args.plot:
        from train.plots import plot_dataset

        plot_dataset(ds, config, lesions, args.plot)
        print(f"plot -> {args.plot}")
    return 0
