"""One module per `fmplan` subcommand; each defines HELP, add_arguments(parser) and run(args) -> int.

Heavy imports (jax, mujoco) happen inside run(), so that `fmplan --help` is instant.
"""
