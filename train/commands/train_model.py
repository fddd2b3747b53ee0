"""`fmplan train`: fit a forward model (E-MDN ensemble or GP) to a push dataset and save a checkpoint."""

from __future__ import annotations

HELP = "train a forward model (E-MDN ensemble or Gaussian process) on a push dataset; save a checkpoint"


def _ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(",") if v.strip() != "")
    except ValueError:
        raise ValueError(f"expected comma-separated integers, got {text!r}") from None


def add_arguments(p) -> None:
    p.add_argument("--model", choices=("emdn", "gp"), default="emdn", help="model kind (default emdn)")
    p.add_argument("--data", required=True, help="dataset file from `fmplan collect` (.npz)")
    p.add_argument("--out", default="model.ckpt", help="checkpoint to write (default model.ckpt)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--angle-dims", default="2", help="state entries that are angles (default 2: the pose's θ)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    e = p.add_argument_group("E-MDN")
    e.add_argument("--members", type=int, default=5, help="ensemble size M (default 5)")
    e.add_argument("--components", type=int, default=3, help="mixture components K per member (default 3)")
    e.add_argument("--hidden", default="64,64", help="hidden layer widths (default 64,64)")
    e.add_argument("--epochs", type=int, default=1000, help="maximum epochs (default 1000; early stopping ends sooner)")
    e.add_argument("--patience", type=int, default=25, help="early-stopping patience in epochs (default 25)")
    e.add_argument("--batch-size", type=int, default=250)
    e.add_argument("--lr", type=float, default=1e-2, help="Adam learning rate (default 1e-2)")
    e.add_argument("--val-fraction", type=float, default=0.1)
    e.add_argument("--bootstrap", action="store_true", help="train each member on its own bootstrap resample")
    e.add_argument("--adversarial", action="store_true", help="adversarial training (Lakshminarayanan et al.)")
    e.add_argument("--prior", choices=("spline", "fourier", "none"), default="spline",
                   help="randomized-prior basis over position (default spline; none = plain ensemble)")
    e.add_argument("--prior-scale", type=float, default=1.5, help="prior scale β in output stds (default 1.5)")
    e.add_argument("--prior-nodes", type=int, default=25, help="spline nodes per position axis (default 25)")
    e.add_argument("--prior-ridge", type=float, default=1e-3, help="ridge λ of the prior conditioning (default 1e-3)")
    g = p.add_argument_group("GP")
    g.add_argument("--gp-steps", type=int, default=200, help="marginal-likelihood optimiser steps (default 200)")
    g.add_argument("--max-points", type=int, default=500, help="training subsample for the O(N^3) GP (default 500)")


def run(args) -> int:
    from train.data import check_output_file

    check_output_file(args.out, others=(args.data,))

    import time

    import jax

    from train.checkpoint import save_model
    from train.data import load_dataset

    ds, data_meta = load_dataset(args.data)
    angle_dims = _ints(args.angle_dims)
    key = jax.random.PRNGKey(args.seed)
    t0 = time.perf_counter()
    meta = {"data": str(args.data), "seed": args.seed, "data_meta": data_meta}
    if args.model == "emdn":
        from dynamics.emdn import EMDN
        from train.emdn import FitConfig, fit

        model = EMDN(3, 1, members=args.members, components=args.components, hidden=_ints(args.hidden),
                     angle_dims=angle_dims, prior_basis=args.prior, prior_scale=args.prior_scale,
                     prior_nodes=args.prior_nodes, prior_ridge=args.prior_ridge)
        config = FitConfig(learning_rate=args.lr, batch_size=args.batch_size, max_epochs=args.epochs,
                           patience=args.patience, val_fraction=args.val_fraction, bootstrap=args.bootstrap,
                           adversarial=args.adversarial, progress=not args.no_progress)
        params, history = fit(model, ds, key, config)
        best = min(history["val_nll"]) if history["n_val"] else float("nan")
        meta["history"] = {k: history[k] for k in ("epochs", "seconds", "n_train", "n_val", "best_epoch")}
        meta["history"]["best_val_nll"] = best
        summary = f"{history['epochs']} epochs, best validation NLL {best:.3f} nats"
    else:
        from dynamics.gp import GP
        from train.gp import fit_dynamics

        model = GP(3, 1, angle_dims)
        params, history = fit_dynamics(model, ds, key, steps=args.gp_steps, max_points=args.max_points,
                                       progress=not args.no_progress)
        meta["history"] = {"points": history["points"], "seconds": history["seconds"],
                           "final_nll": history["nll"][-1] if history["nll"] else None}
        summary = f"{history['points']} points, {args.gp_steps} steps"
    seconds = time.perf_counter() - t0
    save_model(args.out, model, params, meta)
    print(f"trained {args.model} on {len(ds.x)} pushes in {seconds:.1f} s ({summary}) -> {args.out}")
    return 0
