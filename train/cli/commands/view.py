"""`fmplan view RESULT`: replay a saved episode in MuJoCo's interactive viewer.

RESULT is an episode file (`<name>.episode.npz`, `train.viz.render.save_episode`) such as `fmplan demo` writes
beside each video it shows. Its header names the world and its configuration, from which the world's own
`MjModel` is rebuilt; the states play back as qpos (eased between the recorded states), with the goal, the
holes, the path and the trail drawn into the viewer's scene. Without a display (no DISPLAY / WAYLAND_DISPLAY,
or a viewer that cannot start) it says so and exits with 2; `--gif FILE` renders the episode to a GIF
instead, which works anywhere.
"""

from __future__ import annotations

import sys

from train.cli.commands import add_force_flag

HELP = "replay a saved episode (<name>.episode.npz from fmplan demo) in MuJoCo's interactive viewer"


def add_arguments(p) -> None:
    p.add_argument("result", metavar="RESULT", help="an episode file (<name>.episode.npz, written by fmplan demo)")
    p.add_argument("--speed", type=float, default=1.0, help="playback speed (default 1: about 2 steps per second "
                                                            "for pushes, real time for impedance trials)")
    p.add_argument("--loop", action="store_true", help="replay until the window is closed")
    p.add_argument("--gif", default=None, metavar="FILE",
                   help="render the episode to this GIF instead (no display needed)")
    add_force_flag(p, "--gif")


def viewer_unavailable() -> str | None:
    """Why MuJoCo's interactive viewer cannot open here (None: it can be tried)."""
    import os

    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return "no display: DISPLAY and WAYLAND_DISPLAY are not set (the interactive viewer needs a screen)"
    try:
        import glfw
        import mujoco.viewer  # noqa: F401
    except Exception as err:  # noqa: BLE001 - any import failure means no viewer
        return f"MuJoCo's viewer cannot be imported ({type(err).__name__}: {err})"
    if sys.platform == "darwin" and not sys.executable.endswith("mjpython"):
        return "on macOS MuJoCo's passive viewer needs `mjpython -m train.cli view ...`"
    # glfw.init fails without a reachable display; launch_passive would wait for its window forever
    if not glfw.init():
        return "the display cannot be opened (glfw.init failed)"
    return None


def run(args) -> int:
    from train.viz.render import load_episode, render_video

    if not args.speed > 0:
        raise ValueError(f"--speed must be > 0, got {args.speed}")
    if args.gif is not None:
        from train.io.data import check_output_file

        check_output_file(args.gif, args.force, others=(args.result,))
    ep = load_episode(args.result)
    if args.gif is not None:
        path, renderer, frames = render_video(args.gif, ep, frames_per_step=3 if ep.world == "push" else 1,
                                              force=args.force)
        print(f"{ep.describe()}: {frames} frames by {renderer} -> {path}")
        return 0
    reason = viewer_unavailable()
    if reason is not None:
        print(f"fmplan view: {reason}.\n  {args.result} holds a {ep.describe()}; render it without a display with\n"
              f"  fmplan view {args.result} --gif episode.gif", file=sys.stderr)
        return 2
    replay(ep, speed=args.speed, loop=args.loop)
    return 0


def replay(ep, speed: float = 1.0, loop: bool = False) -> None:
    """Play `ep` in `mujoco.viewer.launch_passive` until it ends (or, with loop, until the window closes)."""
    import time

    import mujoco
    import mujoco.viewer

    from train.viz._gl_worker import add_decor
    from train.viz.render import mj_model_of, mujoco_scene, qpos_of, timeline

    model = mj_model_of(ep)
    data = mujoco.MjData(model)
    push = ep.world == "push"
    states, _ = timeline(ep, frames_per_step=6 if push else 1)
    qpos = qpos_of(ep, states)
    spec, arrays = mujoco_scene(ep, states)
    dt = (0.5 / 6 if push else float(ep.meta.get("seconds_per_state", 0.04))) / speed
    with mujoco.viewer.launch_passive(model, data) as viewer:
        cam = spec["camera"]
        viewer.cam.lookat[:], viewer.cam.distance = cam["lookat"], cam["distance"]
        viewer.cam.azimuth, viewer.cam.elevation = cam["azimuth"], cam["elevation"]
        while viewer.is_running():
            for t in range(len(qpos)):
                if not viewer.is_running():
                    return
                t0 = time.perf_counter()
                with viewer.lock():
                    data.qpos[:] = qpos[t]
                    mujoco.mj_forward(model, data)
                    viewer.user_scn.ngeom = 0
                    add_decor(viewer.user_scn, spec["geoms"], spec["trails"], arrays, t)
                viewer.sync()
                time.sleep(max(0.0, dt - (time.perf_counter() - t0)))
            if not loop:
                time.sleep(1.0)
                return
