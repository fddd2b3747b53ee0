"""`fmplan train`: fit a forward model (E-MDN ensemble or GP) to a push dataset and save a checkpoint."""

from __future__ import annotations

from dataclasses import dataclass, field

from train.cli.commands import add_force_flag

HELP = "train a forward model (E-MDN ensemble or Gaussian process) on a push dataset; save a checkpoint"


@dataclass(frozen=True)
class TrainRun:
    """What `fmplan train` trains on; the model and its fit are the `--emdn.*`, `--fit.*` and `--gp.*` flags."""

    model: str = field(default="emdn", metadata={"help": "model kind: emdn (E-MDN ensemble) or gp"})
    data: str | None = field(default=None, metadata={"help": "dataset file from `fmplan collect` (.npz); required",
                                                      "path": True})
    seed: int = 0
    angle_dims: tuple[int, ...] = field(default=(2,), metadata={"help": "state entries that are angles (the pose's θ)"})
    encoding: str = field(default="auto", metadata={
        "help": "the E-MDN's encoding: push (sims.push.PushEncoding: the push's world direction and offset in, the "
                "change along and across the push out; the box from the dataset's world), state (the raw state and "
                "action in, the world-frame change out), auto (push for a dataset of `fmplan collect`, else state)"})
    progress: bool = field(default=True, metadata={"help": "progress of the fit: a bar on a terminal, else a log "
                                                           "line every 10 % of the epochs"})

    def __post_init__(self):
        from dynamics.checks import check_choice, check_int, check_seed

        object.__setattr__(self, "seed", check_seed("seed", self.seed))
        object.__setattr__(self, "angle_dims", tuple(check_int("angle_dims", a, 0) for a in self.angle_dims))
        check_choice("model", self.model, MODELS)
        check_choice("encoding", self.encoding, ENCODINGS)


@dataclass(frozen=True)
class GPFit:
    """The GP's fit (`train.fitting.gp.fit_dynamics`)."""

    steps: int = field(default=200, metadata={"help": "marginal-likelihood optimiser steps, >= 1"})
    max_points: int = field(default=500, metadata={"help": "training subsample for the O(N^3) GP, >= 2"})

    def __post_init__(self):
        from dynamics.checks import check_int
        from train.fitting.gp import MIN_POINTS

        object.__setattr__(self, "steps", check_int("steps", self.steps, 1))
        object.__setattr__(self, "max_points", check_int("max_points", self.max_points, MIN_POINTS))


MODELS = ("emdn", "gp")
ENCODINGS = ("auto", "push", "state")
PUSH_DIMS = dict(state_dim=3, action_dim=1, angle_dims=(2,))  # --help's; the data's dims at run time


def emdn_template():
    """The E-MDN whose field values `--help` and the written config show: the library's defaults, with
    prior_basis "auto" and prior_dims unset as the dataclass declares them (both resolve on the data's dims)."""
    import dataclasses

    from dynamics.emdn import EMDN

    model = EMDN(**PUSH_DIMS)
    for f in ("prior_basis", "prior_dims"):
        object.__setattr__(model, f, next(g.default for g in dataclasses.fields(EMDN) if g.name == f))
    return model


def _encoding(name: str, data_meta, dx: int, du: int):
    """The E-MDN's encoding for `--encoding name` on a dataset of dims (dx, du) and header meta: None (the
    default StateCoding) or the push world's `PushEncoding` (box size from the world config `fmplan collect` saves)."""
    world = data_meta.get("config") if isinstance(data_meta, dict) else None
    if name == "state" or (name == "auto" and not (isinstance(world, dict) and (dx, du) == (3, 1))):
        return None
    if (dx, du) != (3, 1):
        raise ValueError(f"--encoding push needs push data (state 3, action 1), the dataset has {dx}, {du}")
    from sims.push import PushConfig, PushEncoding

    return PushEncoding.for_world(PushConfig.from_json(world) if isinstance(world, dict) else None)


def check_emdn_settings(values: dict) -> None:
    """Check the `--emdn.*` values that do not depend on the data's dims (sizes, scales, σ bounds), before the
    dataset is read: on the `emdn_template`, without prior_dims and prior_basis (checked on the data's dims when
    the model is built)."""
    from train.cli.config import build

    build(emdn_template(), {k: v for k, v in values.items() if k not in ("emdn.prior_dims", "emdn.prior_basis")}, "emdn")


def schema():
    from dynamics.emdn import PRIOR_BASES
    from train.cli.config import Part, Schema
    from train.fitting.emdn import FitConfig

    aliases = {"--members": "emdn.members", "--components": "emdn.components", "--hidden": "emdn.hidden",
               "--prior": "emdn.prior_basis", "--prior-scale": "emdn.prior_scale", "--prior-nodes": "emdn.prior_nodes",
               "--prior-ridge": "emdn.prior_ridge", "--epochs": "fit.max_epochs", "--patience": "fit.patience",
               "--batch-size": "fit.batch_size", "--lr": "fit.learning_rate", "--val-fraction": "fit.val_fraction",
               "--bootstrap": "fit.bootstrap", "--adversarial": "fit.adversarial", "--gp-steps": "gp.steps",
               "--max-points": "gp.max_points"}
    return Schema("train", [
        Part("", TrainRun()),
        Part("emdn", emdn_template(), skip=("state_dim", "action_dim", "angle_dims", "encoding")),
        Part("fit", FitConfig(), skip=("progress",)),
        Part("gp", GPFit(), title="--gp.* (the GP's fit: train.fitting.gp.fit_dynamics)"),
    ], aliases=aliases, choices={"model": MODELS, "encoding": ENCODINGS, "emdn.prior_basis": ("auto",) + tuple(PRIOR_BASES)})


def add_arguments(p) -> None:
    schema().add_arguments(p)
    p.add_argument("--out", default="model.ckpt", help="checkpoint to write")
    add_force_flag(p, "--out and its .config.toml beside it")


def run(args) -> int:
    from train.cli.config import config_path
    from train.io.data import check_output_file

    check_output_file(args.out, args.force, others=(args.data,))
    check_output_file(config_path(args.out, folder=False), args.force, others=(args.out, args.data))

    import dataclasses
    import time

    import jax

    from train import logs
    from train.io.checkpoint import save_model
    from train.cli.config import build, config_path, write_config
    from train.io.data import load_dataset
    from train.io.provenance import provenance

    values = args.config_values
    opts = build(TrainRun(), values)
    if opts.data is None:
        raise ValueError("give the dataset: --data FILE (from `fmplan collect`)")
    from dynamics.emdn import EMDN
    from train.fitting.emdn import FitConfig

    fit_config = build(FitConfig(), values, "fit")
    gp_fit = build(GPFit(), values, "gp")
    check_emdn_settings(values)
    ds, data_meta = load_dataset(opts.data)
    dx, du = int(ds.x.shape[-1]), int(ds.u.shape[-1])
    progress = opts.progress and logs.bars_enabled()
    key = jax.random.PRNGKey(opts.seed)
    t0 = time.perf_counter()
    meta = {"data": str(opts.data), "seed": opts.seed, "data_meta": data_meta, "provenance": provenance(opts.seed)}
    if opts.model == "emdn":
        from train.fitting.emdn import fit

        # built on the data's dims from the given values (prior_basis "auto" resolves on these dims)
        model = EMDN(dx, du, angle_dims=opts.angle_dims, encoding=_encoding(opts.encoding, data_meta, dx, du),
                     **{k[len("emdn."):]: v for k, v in values.items() if k.startswith("emdn.")})
        with logs.stage(f"fit the E-MDN ({model.members} members, {fit_config.max_epochs} epochs at most) on "
                        f"{len(ds.x)} transitions", "train.cli.commands") as info:
            params, history = fit(model, ds, key, dataclasses.replace(fit_config, progress=progress))
            info["epochs"] = history["epochs"]
        best = min(history["val_nll"]) if history["n_val"] else float("nan")
        meta["history"] = {k: history[k] for k in ("epochs", "seconds", "n_train", "n_val", "best_epoch")}
        meta["history"]["best_val_nll"] = best
        summary = f"{history['epochs']} epochs, best validation NLL {best:.3f} nats"
    else:
        from dynamics.gp import GP
        from train.fitting.gp import fit_dynamics

        model = GP(dx, du, opts.angle_dims, encoding=_encoding(opts.encoding, data_meta, dx, du))
        with logs.stage(f"fit the GP ({gp_fit.max_points} points at most, {gp_fit.steps} steps)", "train.cli.commands"):
            params, history = fit_dynamics(model, ds, key, steps=gp_fit.steps, max_points=gp_fit.max_points,
                                           progress=progress)
        meta["history"] = {"points": history["points"], "seconds": history["seconds"],
                           "final_nll": history["nll"][-1] if history["nll"] else None}
        summary = f"{history['points']} points, {gp_fit.steps} steps"
    seconds = time.perf_counter() - t0
    save_model(args.out, model, params, meta, force=args.force)
    emdn = model if opts.model == "emdn" else build(emdn_template(), values, "emdn")
    write_config(config_path(args.out, folder=False), schema(), [opts, emdn, fit_config, gp_fit])
    print(f"trained {opts.model} on {len(ds.x)} transitions in {seconds:.1f} s ({summary}) -> {args.out}")
    return 0
