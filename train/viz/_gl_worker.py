"""MuJoCo's offscreen renderer in a process of its own (`train.viz.render` runs this file by path).

OpenGL is chosen when `mujoco` is imported (`MUJOCO_GL`), and a broken GL driver can take the process down
with it, so `train.viz.render` renders in a child process with `MUJOCO_GL` set to the backend being tried:

    python train/viz/_gl_worker.py FOLDER

FOLDER holds `model.mjb` (the world's own `MjModel`), `arrays.npz` (`qpos` (F, nq) and the trails'
points) and `spec.json` (size, camera, extra geoms); the frames (F, H, W, 3) uint8 come back as
`frames.npy`. This file imports only numpy and mujoco (no JAX, nothing of fmplan), so it starts in well
under a second. `add_decor` is also what `fmplan view` draws into the interactive viewer's scene.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import mujoco
import numpy as np

GEOM_TYPES = ("sphere", "capsule", "cylinder", "box", "ellipsoid")


def add_decor(scene, geoms: list[dict], trails: list[dict], arrays: dict, frame: int) -> None:
    """Append extra geoms to a `mujoco.MjvScene` (the renderer's scene after `update_scene`, or a viewer's
    user scene): `geoms` as given (type, size, pos, rgba, optional 3x3 `mat`), and each trail's points
    `arrays[trail["points"]][: frame + 1]` (all of them for a `"static"` trail) joined by lines of
    `trail["pixels"]` px or capsules of `trail["width"]` m. Stops at the scene's capacity."""
    def free():
        return scene.ngeom < scene.maxgeom

    for g in geoms:
        if not free():
            return
        kind = getattr(mujoco.mjtGeom, f"mjGEOM_{g['type'].upper()}")
        mat = np.asarray(g.get("mat", np.eye(3).ravel()), np.float64).reshape(9)
        mujoco.mjv_initGeom(scene.geoms[scene.ngeom], kind, np.asarray(g["size"], np.float64),
                            np.asarray(g["pos"], np.float64), mat, np.asarray(g["rgba"], np.float32))
        scene.ngeom += 1
    for tr in trails:
        pts = np.asarray(arrays[tr["points"]], np.float64)
        pts = pts if tr.get("static") else pts[: frame + 1]
        rgba = np.asarray(tr["rgba"], np.float32)
        # lines (width in pixels) cost a software GL a fraction of tessellated capsules (width in m)
        kind = mujoco.mjtGeom.mjGEOM_LINE if "pixels" in tr else mujoco.mjtGeom.mjGEOM_CAPSULE
        width = float(tr["pixels"] if "pixels" in tr else tr["width"])
        for a, b in zip(pts[:-1], pts[1:]):
            if not free():
                return
            if np.linalg.norm(b - a) < 1e-6:
                continue
            geom = scene.geoms[scene.ngeom]
            mujoco.mjv_initGeom(geom, kind, np.zeros(3), np.zeros(3), np.eye(3).ravel(), rgba)
            mujoco.mjv_connector(geom, kind, width, a, b)
            scene.ngeom += 1


def make_camera(spec: dict):
    """A free `mujoco.MjvCamera` from {lookat (3,), distance, azimuth, elevation} (m, degrees)."""
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = spec["lookat"]
    cam.distance = float(spec["distance"])
    cam.azimuth = float(spec["azimuth"])
    cam.elevation = float(spec["elevation"])
    return cam


def render(folder: Path) -> None:
    spec = json.loads((folder / "spec.json").read_text("utf-8"))
    with np.load(folder / "arrays.npz", allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    model = mujoco.MjModel.from_binary_path(str(folder / "model.mjb"))
    width, height = int(spec["width"]), int(spec["height"])
    model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width)
    model.vis.global_.offheight = max(int(model.vis.global_.offheight), height)
    if "headlight" in spec:  # (ambient, diffuse): the scenes have no lights of their own
        amb, dif = spec["headlight"]
        model.vis.headlight.ambient[:] = amb
        model.vis.headlight.diffuse[:] = dif
    data = mujoco.MjData(model)
    qpos = arrays["qpos"]
    cam = make_camera(spec["camera"])
    frames = np.empty((qpos.shape[0], height, width, 3), np.uint8)
    with mujoco.Renderer(model, height, width) as renderer:
        for t in range(qpos.shape[0]):
            data.qpos[:] = qpos[t]
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, cam)
            if not spec.get("shadows", True):  # shadows triple a software GL's time per frame
                renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
            add_decor(renderer.scene, spec.get("geoms", []), spec.get("trails", []), arrays, t)
            frames[t] = renderer.render()
    np.save(folder / "frames.npy", frames)


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python _gl_worker.py FOLDER")
    render(Path(sys.argv[1]))
