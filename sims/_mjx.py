"""`mujoco.mjx` for the worlds of `sims`, and the device they put their models on.

MJX's optional Warp backend prints its failed probe on stdout when warp is not installed (the CPU path needs
no Warp), so the import here silences stdout for its duration; every world imports mjx from this module.
`device()` is this process's first device: MJX's own default, `jax.devices()[0]`, is process 0's device in a
multi-process run (`train.sweep.join_cluster`), so every `put_model` / `make_data` names this one.
"""

import contextlib
import io

import jax

with contextlib.redirect_stdout(io.StringIO()):
    from mujoco import mjx  # noqa: E402


def device() -> jax.Device:
    """The device a world's MJX model and data live on: `jax.local_devices()[0]`."""
    return jax.local_devices()[0]


__all__ = ["device", "mjx"]
