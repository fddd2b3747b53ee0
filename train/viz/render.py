"""Episodes as pictures: MuJoCo's own renderer where OpenGL can be had, a top-down drawing where not.

An `Episode` is what one run of a world left behind — its states, one per step, and what is needed to
draw them (the world's configuration, the goal, the path, the σ map). Build one from a push episode
(`push_episode`: an `mppi.runner.EpisodeResult` and an index), an impedance trial (`impedance_episode`:
a `train.experiments.impedance.run_experiment` result) or a two-link arm run (`arm_episode`), then

    frames, backend = render_frames(episode)       # (F, H, W, 3) uint8; backend "mujoco-egl", ... or "matplotlib"
    write_gif("episode.gif", frames, fps=8)

Two renderers draw the same states:
- **MuJoCo** (`backend="mujoco"`): `mujoco.Renderer` of the world's own `MjModel` (the push world's MJCF,
  `sims/assets/two_link.xml`, the impedance task's scene), the state set as `qpos`, with the goal, the
  holes, the path and the trail added to the scene as extra geoms. OpenGL is chosen when mujoco is imported,
  so the frames are rendered in a child process (`train/viz/_gl_worker.py`) with `MUJOCO_GL` set to each of
  `gl_candidates()` in turn (the user's `MUJOCO_GL` if set, else egl, osmesa, and glfw where a display is);
  the first that renders is remembered (`gl_backend`). A driver that crashes takes only the child down.
- **top-down matplotlib** (`backend="matplotlib"`, always works): the box as a rotated square over the σ map
  with the holes and the lesion; the arm as two links; the effector on its spring as a point with its
  trail, from above and from the side.
`backend="auto"` (the default) takes MuJoCo where a GL backend renders and falls back otherwise (logged).

Output is an animated GIF written by Pillow (which matplotlib already depends on): an `<img>` plays it in
any browser and in Markdown, with no codec and no extra dependency. Frames are written atomically
(`train.io.data.atomic_write_bytes`), with fmplan's name as the GIF's comment; an existing file that fmplan did not
write is replaced only with `force` (`train.io.data.check_output_file`).

Saved episodes (`save_episode` / `load_episode`, what `fmplan view` replays): an `.npz` of the arrays
(`states` and the extras) with a JSON header (format "fmplan.episode") naming the world and its
configuration, from which `mj_model_of` rebuilds the `MjModel`. How each world is drawn (its model, qpos, scene,
captions and top-down view) is `train.viz.worlds`'s.
"""

from __future__ import annotations

import dataclasses
import io
import json
import logging
import math
import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import mujoco
import numpy as np
from matplotlib import font_manager
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from PIL import Image, ImageDraw, ImageFont

from dynamics.checks import check_choice
from train.io.data import atomic_write_bytes, check_output_file, npz_bytes, read_npz, software_tag, to_json
from train.viz.worlds import DRAWINGS, camera_spec

log = logging.getLogger("fmplan.render")

EPISODE_FORMAT = "fmplan.episode"
EPISODE_VERSION = 1
WORLDS = tuple(DRAWINGS)  # ("push", "two_link", "impedance"): train.viz.worlds draws each
BACKENDS = ("auto", "mujoco", "matplotlib")
_GL_DISABLED = ("disable", "disabled", "off", "false", "0")
_WORKER = Path(__file__).resolve().parent / "_gl_worker.py"


# ------------------------------------------------------------------------------------------------ episodes
@dataclass
class Episode:
    """One run of a world, ready to draw.

    world: "push" (state (x, y, θ) at rest after each push), "two_link" (q1, q2, q̇1, q̇2) or "impedance"
    (the effector's site position (x, y, z)). states: (T, dx), T ≥ 1, one per step. meta: JSON-able —
    the world's configuration ("config" for push, "task"/"ee" for impedance), "label", "outcome",
    "seconds_per_state", "step" (what one state step is). extras: name -> array — "goal" (dx,) or (2,),
    "waypoints" (N, 2), "lesion" (cx, cy, r), "sigma_xs" (nx,), "sigma_ys" (ny,), "sigma" (ny, nx),
    "reference" (T, 3), "anchors" (n, 3).
    """

    world: str
    states: np.ndarray
    meta: dict = field(default_factory=dict)
    extras: dict = field(default_factory=dict)

    def __post_init__(self):
        check_choice("world", self.world, WORLDS)
        self.states = np.asarray(self.states, np.float64)
        if self.states.ndim != 2 or self.states.shape[0] < 1:
            raise ValueError(f"states must have shape (T, dx) with T >= 1, got {self.states.shape}")
        if not np.all(np.isfinite(self.states)):
            raise ValueError("states hold NaN or inf")
        self.extras = {k: np.asarray(v, np.float64) for k, v in self.extras.items()}

    @property
    def label(self) -> str:
        return str(self.meta.get("label", self.world))

    def describe(self) -> str:
        out = self.meta.get("outcome")
        out = OUTCOME_TEXT.get(self.world, {}).get(out, out)
        return f"{self.world} episode, {self.states.shape[0]} states" + (f", {out}" if out else "")


def _outcome(success: bool, failed: bool) -> str:
    return "success" if success else ("failed" if failed else "timeout")


OUTCOME_TEXT = {name: d.outcome_text for name, d in DRAWINGS.items() if d.outcome_text}


def push_episode(result, index: int, world, goal=None, label: str = "", sigma_grid=None, lesion=None,
                 goal_tol: float | None = None) -> Episode:
    """Episode `index` of a push `EpisodeResult` (states up to its last applied push) on `world` (a
    `sims.push.PushWorld`). goal: (3,) its goal pose; sigma_grid: (xs, ys, σ) as
    `train.experiments.push_plots.heat_grid` returns; lesion: a `sims.push.Circle`; goal_tol: success
    radius, m."""
    e = int(index)
    steps = int(np.asarray(result.steps)[e])
    states = np.asarray(result.states)[e, : steps + 1]
    outcome = _outcome(bool(np.asarray(result.success)[e]), bool(np.asarray(result.failed)[e]))
    meta = {"config": world.config.to_json(), "label": label, "outcome": outcome, "episode": e, "steps": steps,
            "step": "one push (1 N for 1 s at a point of the box's side, then sliding to rest)"}
    if goal_tol is not None:
        meta["goal_tol"] = float(goal_tol)
    extras = {}
    if goal is not None:
        extras["goal"] = np.asarray(goal)
    if getattr(result, "waypoints", None) is not None:
        extras["waypoints"] = np.asarray(result.waypoints)[e]
    if sigma_grid is not None:
        extras["sigma_xs"], extras["sigma_ys"], extras["sigma"] = (np.asarray(a) for a in sigma_grid)
    if lesion is not None:
        extras["lesion"] = np.asarray([*lesion.center, lesion.radius])
    return Episode("push", states, meta, extras)


def impedance_episode(result: dict, stage: str = "adaptive", trial: int = 0, max_states: int = 90,
                      label: str | None = None) -> Episode:
    """Trial `trial` of `stage` of an impedance experiment (`train.experiments.impedance.run_experiment`,
    recorded with a log): the effector's site position and its reference, at most `max_states` of the
    logged steps (evenly strided); label: the stage's caption (default: its name). Only the Cartesian effector's
    qpos is its site position, so the arm7's trials draw top-down only."""

    stages = result["stages"]
    if stage not in stages or stages[stage]["log"] is None:
        raise ValueError(f"stage {stage!r} has no log in this result (stages: {sorted(stages)})")
    lg = stages[stage]["log"]
    n = np.asarray(lg.x).shape[1]
    stride = max(1, math.ceil(n / max_states))
    x = np.asarray(lg.x)[trial, ::stride]
    ref = np.asarray(lg.x_ref)[trial, ::stride]
    exp = result["config"]
    meta = {"task": exp.task, "ee": exp.ee, "stage": stage, "trial": int(trial), "label": label or stage,
            "seconds_per_state": float(result["dt"]) * exp.record_every * stride,
            "step": f"{exp.record_every * stride} control steps of {1e3 * float(result['dt']):g} ms",
            "task_config": _plain(dataclasses.asdict(result["task"])) if dataclasses.is_dataclass(result["task"]) else {}}
    extras = {"reference": ref}
    anchors = getattr(result["task"], "anchors", None)
    if callable(anchors):
        extras["anchors"] = np.asarray(anchors())
    return Episode("impedance", x, meta, extras)


def arm_episode(states, goal_xy=None, label: str = "", outcome: str | None = None, seconds_per_state: float = 0.1) -> Episode:
    """A two-link arm run: states (T, 4) = (q1, q2, q̇1, q̇2) of `sims.two_link`; goal_xy: the target (2,), m."""
    meta = {"label": label, "seconds_per_state": seconds_per_state, "step": f"{seconds_per_state:g} s"}
    if outcome is not None:
        meta["outcome"] = outcome
    extras = {} if goal_xy is None else {"goal": np.asarray(goal_xy)}
    return Episode("two_link", states, meta, extras)


def _plain(v):
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.ndarray):
        return v.tolist()
    return v


# ------------------------------------------------------------------------------------------------ files
def save_episode(path: str | os.PathLike, ep: Episode, force: bool = False) -> Path:
    """Write `ep` as an `.npz` (states, extras) with a JSON header naming the world; atomically. An existing
    file at path is replaced only when fmplan wrote it, or with `force` (`train.io.data.check_output_file`)."""
    check_output_file(path, force)
    header = {"format": EPISODE_FORMAT, "version": EPISODE_VERSION, "world": ep.world, "meta": json.loads(to_json(ep.meta))}
    arrays = {"states": ep.states, **{f"extra_{k}": v for k, v in ep.extras.items()}}
    return atomic_write_bytes(path, npz_bytes(arrays, header))


def load_episode(path: str | os.PathLike) -> Episode:
    """Read a file written by `save_episode`; anything else is refused with a message (ValueError)."""
    arrays, header = read_npz(path, EPISODE_FORMAT, EPISODE_VERSION,
                              what="an episode file (<name>.episode.npz, from fmplan demo)")
    if "states" not in arrays:
        raise ValueError(f"{path}: episode file lacks its states")
    if header.get("world") not in WORLDS:
        raise ValueError(f"{path}: unknown world {header.get('world')!r} (known: {WORLDS})")
    extras = {k[len("extra_"):]: v for k, v in arrays.items() if k.startswith("extra_")}
    try:
        return Episode(header["world"], arrays["states"], header.get("meta") or {}, extras)
    except ValueError as err:
        raise ValueError(f"{path}: {err}") from None


# ------------------------------------------------------------------------------------------------ models
def mj_model_of(ep: Episode):
    """The world's own `mujoco.MjModel`, rebuilt from the episode's header (`train.viz.worlds`)."""
    return DRAWINGS[ep.world].mj_model(ep)


def qpos_of(ep: Episode, states: np.ndarray | None = None) -> np.ndarray:
    """The model's qpos (T, nq) of the states: the push box's (x, y, θ) joints, the arm's (q1, q2), the
    Cartesian effector's slides (its site position). Raises ValueError where states do not give qpos."""
    return DRAWINGS[ep.world].qpos(ep, ep.states if states is None else np.asarray(states, np.float64))


def mujoco_scene(ep: Episode, states: np.ndarray) -> tuple[dict, dict]:
    """The camera, the extra geoms and the trails of `ep` at the frame states (F, dx), for `_gl_worker`:
    (spec without size, arrays)."""
    return DRAWINGS[ep.world].scene(ep, states)


def timeline(ep: Episode, frames_per_step: int = 1, hold: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """States at the frames: `frames_per_step` per step, eased between the recorded states (the push box
    accelerates and comes to rest; its heading turns the short way), then the last state `hold` more
    times. Returns (states (F, dx), step (F,) float: the step each frame shows)."""
    s = ep.states
    k = max(1, int(frames_per_step))
    if s.shape[0] == 1 or k == 1:
        out, step = s, np.arange(s.shape[0], dtype=float)
    else:
        frac = np.arange(k) / k
        ease = frac * frac * (3 - 2 * frac)
        delta = np.diff(s, axis=0)
        for a in DRAWINGS[ep.world].angle_dims:  # the short way round
            delta[:, a] = (delta[:, a] + np.pi) % (2 * np.pi) - np.pi
        out = (s[:-1, None, :] + ease[None, :, None] * delta[:, None, :]).reshape(-1, s.shape[1])
        out = np.concatenate([out, s[-1:]])
        step = np.concatenate([(np.arange(s.shape[0] - 1)[:, None] + frac[None]).ravel(), [s.shape[0] - 1]])
    if hold > 0:
        out = np.concatenate([out, np.repeat(out[-1:], hold, 0)])
        step = np.concatenate([step, np.full(hold, step[-1])])
    return out, step


# ------------------------------------------------------------------------------------------------ GL
_GL: dict[str, Any] = {"ok": None, "failed": {}}


def gl_candidates() -> tuple[str, ...]:
    """The MUJOCO_GL backends to try: the user's MUJOCO_GL where set (none where it disables GL), else egl,
    osmesa and, where a display is, glfw."""
    user = os.environ.get("MUJOCO_GL", "").strip().lower()
    if user in _GL_DISABLED:
        return ()
    if user:
        return (user,)
    display = bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) or sys.platform == "darwin"
    return ("egl", "osmesa") + (("glfw",) if display else ())


def gl_failures() -> dict[str, str]:
    """Why each backend tried so far did not render (backend -> the tail of its error)."""
    return dict(_GL["failed"])


def gl_backend(refresh: bool = False) -> str | None:
    """The first of `gl_candidates()` in which MuJoCo renders a frame (in a child process), or None where
    none does; remembered for the process (refresh: try again)."""
    if refresh:
        _GL.update(ok=None, failed={})
    if _GL["ok"] is None:
        probe = mujoco.MjModel.from_xml_string(
            "<mujoco><worldbody><geom type='sphere' size='0.1' rgba='1 0 0 1'/></worldbody></mujoco>")
        _GL["ok"] = ""
        for name in gl_candidates():
            if name in _GL["failed"]:
                continue
            try:
                _run_worker(name, probe, np.zeros((1, 0)), {"width": 8, "height": 8, "camera": camera_spec((0, 0, 0), 1.0, 90, -45)}, {})
            except RuntimeError as err:
                _GL["failed"][name] = str(err)
                continue
            _GL["ok"] = name
            break
    return _GL["ok"] or None


def _run_worker(backend: str, model, qpos: np.ndarray, spec: dict, arrays: dict, timeout: float = 300.0) -> np.ndarray:
    """Render qpos (F, nq) of model in a child process with MUJOCO_GL=backend; RuntimeError if it fails."""
    env = dict(os.environ, MUJOCO_GL=backend)
    env.pop("PYOPENGL_PLATFORM", None)
    if backend in ("egl", "osmesa"):
        env["PYOPENGL_PLATFORM"] = backend
    with tempfile.TemporaryDirectory(prefix="fmplan-render-") as tmp:
        folder = Path(tmp)
        mujoco.mj_saveModel(model, str(folder / "model.mjb"), None)
        np.savez(folder / "arrays.npz", qpos=np.asarray(qpos, np.float64), **arrays)
        (folder / "spec.json").write_text(json.dumps(spec), "utf-8")
        try:
            proc = subprocess.run([sys.executable, str(_WORKER), str(folder)], env=env, capture_output=True,
                                  text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            raise RuntimeError(f"MUJOCO_GL={backend}: no frames after {timeout:.0f} s") from None
        if proc.returncode != 0 or not (folder / "frames.npy").exists():
            tail = (proc.stderr or proc.stdout or "").strip().splitlines()[-1:] or [f"exit code {proc.returncode}"]
            raise RuntimeError(f"MUJOCO_GL={backend}: {tail[0][:300]}")
        return np.load(folder / "frames.npy")


# ------------------------------------------------------------------------------------------------ frames
def render_frames(ep: Episode, backend: str = "auto", size: tuple[int, int] = (400, 400), frames_per_step: int = 1,
                  hold: int = 0, colorbar: bool = True, vmin: float | None = None, vmax: float | None = None,
                  caption: bool = True) -> tuple[np.ndarray, str]:
    """Frames (F, H, W, 3) uint8 of `ep` and the renderer that drew them ("mujoco-<MUJOCO_GL>" or
    "matplotlib"). size: (width, height) px; frames_per_step, hold: see `timeline`. backend "auto": MuJoCo
    where a GL backend renders (else matplotlib, logged); "mujoco": MuJoCo or RuntimeError saying why;
    "matplotlib": top-down. colorbar, vmin, vmax: the σ map's colour bar and scale (top-down push)."""
    check_choice("backend", backend, BACKENDS)
    states, step = timeline(ep, frames_per_step, hold)
    texts = [_frame_text(ep, s, last=(i >= len(step) - 1 - hold)) for i, s in enumerate(step)] if caption else None
    if backend in ("auto", "mujoco"):
        reason = None
        try:
            qpos = qpos_of(ep, states)
        except ValueError as err:
            reason = str(err)
        gl = None if reason else gl_backend()
        if gl is None and reason is None:
            reason = "no OpenGL backend renders here (" + ("; ".join(f"{v}" for v in gl_failures().values())
                                                           or "MUJOCO_GL disables it") + ")"
        if gl is not None:
            spec, arrays = mujoco_scene(ep, states)
            w, h = size
            try:
                frames = _run_worker(gl, mj_model_of(ep), qpos, {**spec, "width": w, "height": h}, arrays)
            except RuntimeError as err:
                reason = str(err)
            else:
                if texts is not None:
                    frames = _caption(frames, texts)
                return frames, f"mujoco-{gl}"
        if backend == "mujoco":
            raise RuntimeError(f"MuJoCo cannot render here: {reason}")
        log.info("MuJoCo renderer unavailable (%s); drawing top-down with matplotlib", reason)
    return topdown_frames(ep, states, step, size, texts, colorbar=colorbar, vmin=vmin, vmax=vmax), "matplotlib"


def _frame_text(ep: Episode, step: float, last: bool) -> str:
    n = ep.states.shape[0] - 1
    k = int(math.floor(step + 1e-9))
    text = f"{ep.label}: {DRAWINGS[ep.world].where(ep, step, k, n)}"
    out = ep.meta.get("outcome")
    if last and out:
        text += " - " + OUTCOME_TEXT.get(ep.world, {}).get(out, out)
    return text


def _caption(frames: np.ndarray, texts: Sequence[str], strip: int = 20) -> np.ndarray:
    """The frames with a white strip of text above each."""
    try:
        font = ImageFont.truetype(font_manager.findfont("DejaVu Sans"), 13)  # has γ, σ, θ
    except (OSError, ValueError, ImportError):
        font = ImageFont.load_default()
    out = []
    for f, t in zip(frames, texts):
        im = Image.new("RGB", (f.shape[1], f.shape[0] + strip), "white")
        im.paste(Image.fromarray(f), (0, strip))
        ImageDraw.Draw(im).text((4, 3), t, fill="black", font=font)
        out.append(np.asarray(im))
    return np.stack(out)


def side_by_side(*videos: np.ndarray, gap: int = 6) -> np.ndarray:
    """Videos (F_i, H_i, W_i, 3) next to each other, the shorter ones holding their last frame, the lower ones
    padded white below: (max F, max H, Σ W + gaps, 3)."""
    n = max(v.shape[0] for v in videos)
    h = max(v.shape[1] for v in videos)
    cols = []
    for i, v in enumerate(videos):
        v = np.concatenate([v, np.repeat(v[-1:], n - v.shape[0], 0)]) if v.shape[0] < n else v
        if v.shape[1] < h:
            v = np.concatenate([v, np.full((n, h - v.shape[1], v.shape[2], 3), 255, np.uint8)], 1)
        cols.append(v)
        if i < len(videos) - 1 and gap:
            cols.append(np.full((n, h, gap, 3), 255, np.uint8))
    return np.concatenate(cols, axis=2)


def write_gif(path: str | os.PathLike, frames: np.ndarray, fps: float = 10.0, loop: bool = True,
              force: bool = False) -> Path:
    """Frames (F, H, W, 3) uint8 as an animated GIF (Pillow), written atomically; returns the path. The GIF's
    comment is `train.io.data.software_tag()`; an existing file at path is replaced only when fmplan wrote it,
    or with `force` (`train.io.data.check_output_file`)."""
    path = Path(path)
    if path.suffix.lower() != ".gif":
        raise ValueError(f"{path}: videos are written as GIF (Pillow); give a .gif name")
    check_output_file(path, force)
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[0] < 1 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ValueError(f"frames must be (F, H, W, 3) uint8 with F >= 1, got {frames.shape} {frames.dtype}")
    images = [Image.fromarray(f).quantize(colors=255, method=Image.Quantize.MEDIANCUT) for f in frames]
    buf = io.BytesIO()
    images[0].save(buf, format="GIF", save_all=True, append_images=images[1:], duration=max(20, int(round(1000 / fps))),
                   loop=0 if loop else 1, disposal=1, comment=software_tag().encode("utf-8"))
    return atomic_write_bytes(path, buf.getvalue())


def render_video(path: str | os.PathLike, episodes: Episode | Sequence[Episode], backend: str = "auto",
                 size: tuple[int, int] = (400, 400), fps: float | None = None, frames_per_step: int = 1,
                 hold: int = 6, vmin: float | None = None, vmax: float | None = None,
                 force: bool = False) -> tuple[Path, str, int]:
    """One or several episodes (side by side, in one renderer) as a GIF at `path`. fps: default real time
    where the episode has seconds_per_state (capped at 25), else 8. force: as `write_gif`'s, checked before
    rendering. Returns (path, renderer, frames)."""
    eps = [episodes] if isinstance(episodes, Episode) else list(episodes)
    if not eps:
        raise ValueError("render_video needs at least one episode")
    check_output_file(path, force)
    if vmin is None or vmax is None:  # one σ scale over the panels
        sig = [e.extras["sigma"] for e in eps if "sigma" in e.extras]
        if sig:
            vmin = float(min(s.min() for s in sig)) if vmin is None else vmin
            vmax = float(max(s.max() for s in sig)) if vmax is None else vmax
    videos, used = [], None
    for i, ep in enumerate(eps):
        frames, b = render_frames(ep, backend if used is None else ("mujoco" if used.startswith("mujoco") else "matplotlib"),
                                  size, frames_per_step, hold, colorbar=(i == len(eps) - 1), vmin=vmin, vmax=vmax)
        used = used or b
        videos.append(frames)
    frames = side_by_side(*videos) if len(videos) > 1 else videos[0]
    if fps is None:
        sps = float(eps[0].meta.get("seconds_per_state", 0.0))
        fps = min(25.0, frames_per_step / sps) if sps > 0 else 8.0
    return write_gif(path, frames, fps, force=force), used, int(frames.shape[0])


# ------------------------------------------------------------------------------------------------ top-down
def topdown_frames(ep: Episode, states: np.ndarray, step: np.ndarray, size: tuple[int, int] = (400, 400),
                   texts: Sequence[str] | None = None, colorbar: bool = True, vmin: float | None = None,
                   vmax: float | None = None) -> np.ndarray:
    """The top-down matplotlib drawing of `ep` at the frame states (F, dx): (F, H, W, 3) uint8."""
    dpi = 100
    w, h = size
    drawing = DRAWINGS[ep.world]
    fig = Figure(figsize=((2 * w if drawing.wide else w) / dpi, h / dpi), dpi=dpi)  # wide: a top and a side view
    canvas = FigureCanvasAgg(fig)
    draw = drawing.view(fig, ep, states, colorbar, vmin, vmax)
    frames = []
    for i in range(states.shape[0]):  # noqa: B007
        draw.update(i)
        if texts is not None:
            fig.suptitle(texts[i], fontsize=8)
        canvas.draw()
        frames.append(np.asarray(canvas.buffer_rgba())[..., :3].copy())
    return np.stack(frames)
