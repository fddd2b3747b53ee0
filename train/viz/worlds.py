"""How each world is drawn: one class per `Episode.world`, which `train.viz.render` looks up in `DRAWINGS`.

A drawing knows its world: the `mujoco.MjModel` to rebuild from an episode's header (`mj_model`), the qpos that its
states set (`qpos`), which state entries are angles (eased the short way between states), the extra geoms, trails
and camera of MuJoCo's scene (`scene`), what a frame's caption says (`where`, `outcome_text`) and the top-down
matplotlib view (`view`, `wide`: a top and a side panel). Another world is drawn by adding a class here and its
name to `DRAWINGS`; `render` has no branch on the world.
"""

from __future__ import annotations

import math
from typing import Any

import mujoco
import numpy as np
from matplotlib.colors import to_rgba
from matplotlib.patches import Circle as CirclePatch
from matplotlib.patches import Polygon, Rectangle

from sims.push import Circle, PushConfig, mjcf
from sims.tasks import make_task
from sims.two_link import HAZARD, LINK_LENGTHS, TWO_LINK_XML
from train.viz.plots import OUTCOME_COLOURS, SIGMA_CMAP, outline


def camera_spec(lookat, distance, azimuth, elevation) -> dict:
    """A free camera for `train/viz/_gl_worker.py`: lookat (3,) m, distance m, azimuth and elevation in degrees."""
    return {"lookat": [float(v) for v in lookat], "distance": float(distance), "azimuth": float(azimuth),
            "elevation": float(elevation)}


def _outcome_colour(ep) -> str:
    return OUTCOME_COLOURS.get(ep.meta.get("outcome"), OUTCOME_COLOURS["timeout"])


def _rgba(colour) -> tuple[float, float, float, float]:
    return tuple(float(v) for v in to_rgba(colour))


def _spec(camera: dict, geoms: list, trails: list, arrays: dict, headlight: list) -> tuple[dict, dict]:
    """A `Drawing.scene`: (spec without size, arrays); headlight: (ambient, diffuse)."""
    return {"camera": camera, "geoms": geoms, "trails": trails, "headlight": headlight, "shadows": False}, arrays


def _disc(geoms: list, xy, r, z, rgba) -> None:
    geoms.append({"type": "cylinder", "size": [r, 0.002, 0], "pos": [xy[0], xy[1], z], "rgba": rgba})


class PushView:
    def __init__(self, fig, ep, states, colorbar, vmin, vmax):
        cfg = PushConfig.from_json(ep.meta["config"])
        self.states, self.half = states, np.asarray(cfg.box_size) / 2
        w, d = cfg.table_size
        ax = fig.add_axes((0.12, 0.1, 0.68 if colorbar else 0.82, 0.8))
        ex = ep.extras
        if "sigma" in ex:
            im = ax.imshow(ex["sigma"], origin="lower", extent=(0, w, 0, d), cmap=SIGMA_CMAP, vmin=vmin, vmax=vmax,
                           interpolation="bilinear")
            if colorbar:
                cax = fig.add_axes((0.84, 0.1, 0.03, 0.8))
                fig.colorbar(im, cax=cax).set_label("epistemic σ of (x, y) [m]", fontsize=7)
                cax.tick_params(labelsize=6)
        else:
            ax.set_facecolor("#d9d9cf")
        for hole in cfg.holes:
            if isinstance(hole, Circle):
                ax.add_patch(CirclePatch(hole.center, hole.radius, color="black", alpha=0.85, lw=0))
            else:
                ax.add_patch(Rectangle(hole.lo, hole.hi[0] - hole.lo[0], hole.hi[1] - hole.lo[1], color="black", alpha=0.85, lw=0))
        if "lesion" in ex:
            cx, cy, r = ex["lesion"]
            ax.add_patch(CirclePatch((cx, cy), r, fill=False, ls="--", ec="white", lw=1.0))
        if "waypoints" in ex:
            wp = ex["waypoints"]
            ax.plot(wp[:, 0], wp[:, 1], ":o", color="white", lw=0.9, ms=2.0, alpha=0.9)
        if "goal" in ex:
            g = ex["goal"]
            ax.add_patch(CirclePatch(g[:2], float(ep.meta.get("goal_tol", 0.3)), fill=False, ec="white", lw=1.0))
            ax.plot(g[0], g[1], "*", color="white", ms=9, mec="black", mew=0.6)
        s0 = states[0]
        ax.plot(s0[0], s0[1], "o", color="white", ms=4, mec="black", mew=0.5)
        colour = _outcome_colour(ep)
        (self.trail,) = ax.plot([], [], "-", color=colour, lw=1.6, path_effects=outline(1.6))
        self.box = ax.add_patch(Polygon(np.zeros((4, 2)), closed=True, fc="white", ec="black", lw=0.8, zorder=5))
        ax.set_xlim(0, w)
        ax.set_ylim(0, d)
        ax.set_aspect("equal")
        ax.tick_params(labelsize=6)
        ax.set_xlabel("x [m]", fontsize=7)
        ax.set_ylabel("y [m]", fontsize=7)

    def update(self, i):
        s = self.states
        self.trail.set_data(s[: i + 1, 0], s[: i + 1, 1])
        x, y, th = s[i, :3]
        lx, ly = self.half
        c, sn = math.cos(th), math.sin(th)
        corners = np.array([[-lx, -ly], [lx, -ly], [lx, ly], [-lx, ly]])
        self.box.set_xy(corners @ np.array([[c, sn], [-sn, c]]) + (x, y))


class ArmView:
    def __init__(self, fig, ep, states, colorbar, vmin, vmax):
        self.states, (self.l1, self.l2) = states, LINK_LENGTHS
        ax = fig.add_axes((0.12, 0.1, 0.82, 0.8))
        ax.set_facecolor("#d9d9cf")
        ax.add_patch(CirclePatch(HAZARD.center, HAZARD.radius, color="#ff3030", alpha=0.5, lw=0))
        if "goal" in ep.extras:
            g = ep.extras["goal"]
            ax.plot(g[0], g[1], "*", color="white", ms=10, mec="black", mew=0.6)
        colour = _outcome_colour(ep)
        (self.trail,) = ax.plot([], [], "-", color=colour, lw=1.4, path_effects=outline(1.4))
        (self.links,) = ax.plot([], [], "-o", color="#2060c0", lw=5, ms=6, mfc="white", mec="black", solid_capstyle="round")
        r = self.l1 + self.l2 + 0.1
        ax.set_xlim(-r, r)
        ax.set_ylim(-r, r)
        ax.set_aspect("equal")
        ax.tick_params(labelsize=6)
        ax.set_xlabel("x [m]", fontsize=7)
        ax.set_ylabel("y [m]", fontsize=7)
        q1, q12 = states[:, 0], states[:, 0] + states[:, 1]
        self.elbow = np.stack([self.l1 * np.cos(q1), self.l1 * np.sin(q1)], -1)
        self.tip = self.elbow + np.stack([self.l2 * np.cos(q12), self.l2 * np.sin(q12)], -1)

    def update(self, i):
        self.trail.set_data(self.tip[: i + 1, 0], self.tip[: i + 1, 1])
        pts = np.array([[0.0, 0.0], self.elbow[i], self.tip[i]])
        self.links.set_data(pts[:, 0], pts[:, 1])


class SpringView:
    def __init__(self, fig, ep, states, colorbar, vmin, vmax):
        self.states = states
        ex = ep.extras
        anchors = ex.get("anchors", np.zeros((0, 3)))
        ref = ex.get("reference")
        pts = np.concatenate([states[:, :3], anchors] + ([ref] if ref is not None else []))
        lo, hi = pts.min(0), pts.max(0)
        pad = 0.15 * max(float((hi - lo).max()), 0.05)
        self.views = []
        for k, (a, b, name) in enumerate(((0, 1, "from above"), (0, 2, "from the side"))):
            ax = fig.add_axes((0.08 + 0.5 * k, 0.12, 0.4, 0.76))
            ax.set_facecolor("#f4f4f0")
            if ref is not None:
                ax.plot(ref[:, a], ref[:, b], "--", color="#d02020", lw=0.8, alpha=0.7, label="reference")
            ax.plot(anchors[:, a], anchors[:, b], "s", color="black", ms=4)
            springs = [ax.plot([], [], "-", color="0.45", lw=1.0)[0] for _ in anchors]
            (trail,) = ax.plot([], [], "-", color="#1f50c0", lw=1.2)
            (point,) = ax.plot([], [], "o", color="#1f50c0", ms=7, mec="black", mew=0.6)
            ax.set_xlim(lo[a] - pad, hi[a] + pad)
            ax.set_ylim(lo[b] - pad, hi[b] + pad)
            ax.set_aspect("equal", adjustable="datalim")
            ax.set_title(name, fontsize=7)
            ax.tick_params(labelsize=6)
            ax.set_xlabel(f"{'xyz'[a]} [m]", fontsize=7)
            ax.set_ylabel(f"{'xyz'[b]} [m]", fontsize=7)
            self.views.append((a, b, springs, trail, point, anchors))

    def update(self, i):
        s = self.states
        for a, b, springs, trail, point, anchors in self.views:
            for line, anc in zip(springs, anchors):
                line.set_data([anc[a], s[i, a]], [anc[b], s[i, b]])
            trail.set_data(s[: i + 1, a], s[: i + 1, b])
            point.set_data([s[i, a]], [s[i, b]])


class Drawing:
    """What every world's drawing gives (see the module's docstring): a subclass sets name, view (and angle_dims,
    outcome_text, wide where they apply) and writes mj_model, qpos and scene; `where` defaults to a time caption."""

    name = ""
    angle_dims: tuple[int, ...] = ()
    outcome_text: dict[str, str] = {}
    wide = False
    view: Any = None

    def mj_model(self, ep):
        raise NotImplementedError

    def qpos(self, ep, states: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def scene(self, ep, states: np.ndarray) -> tuple[dict, dict]:
        """MuJoCo's scene at the frame states (F, dx) for `train/viz/_gl_worker.py`: (spec without size: its camera,
        extra geoms, trails and headlight; the trails' arrays), as `_spec` makes it."""
        raise NotImplementedError

    def where(self, ep, step: float, k: int, n: int) -> str:
        sps = float(ep.meta.get("seconds_per_state", 0.0))
        return f"t = {step * sps:.2f} s" if sps else f"step {k}/{n}"


class PushDrawing(Drawing):
    """The push world: the box's (x, y, θ) joints, the table with its holes, the lesion, the goal and the path."""

    name = "push"
    view = PushView
    angle_dims = (2,)
    outcome_text = {"success": "reached the goal", "failed": "fell into the hole", "timeout": "out of pushes"}

    def mj_model(self, ep):
        return mujoco.MjModel.from_xml_string(mjcf(PushConfig.from_json(ep.meta["config"])))

    def qpos(self, ep, states):
        return states[:, :3]

    def scene(self, ep, states):
        geoms, trails, arrays, ex = [], [], {}, ep.extras
        cfg = PushConfig.from_json(ep.meta["config"])
        w, d = cfg.table_size
        if "lesion" in ex:
            _disc(geoms, ex["lesion"][:2], ex["lesion"][2], 0.001, [0.35, 0.35, 0.9, 0.3])
        for h in cfg.holes:
            if isinstance(h, Circle):
                _disc(geoms, h.center, h.radius, 0.002, [0.02, 0.02, 0.02, 1])
            else:
                c = [(a + b) / 2 for a, b in zip(h.lo, h.hi)]
                geoms.append({"type": "box", "size": [(h.hi[0] - h.lo[0]) / 2, (h.hi[1] - h.lo[1]) / 2, 0.002],
                              "pos": [c[0], c[1], 0.002], "rgba": [0.02, 0.02, 0.02, 1]})
        if "goal" in ex:
            _disc(geoms, ex["goal"][:2], float(ep.meta.get("goal_tol", 0.3)), 0.003, [0.1, 0.8, 0.1, 0.6])
        if "waypoints" in ex:
            wp = ex["waypoints"]
            arrays["waypoints"] = np.concatenate([wp[:, :2], np.full((len(wp), 1), 0.03)], 1)
            trails.append({"points": "waypoints", "rgba": [1, 1, 1, 0.8], "pixels": 1.5, "static": True})
            for p in wp:
                geoms.append({"type": "sphere", "size": [0.06, 0, 0], "pos": [p[0], p[1], 0.03], "rgba": [1, 1, 1, 0.9]})
        arrays["trail"] = np.concatenate([states[:, :2], np.full((len(states), 1), 0.02)], 1)
        trails.append({"points": "trail", "rgba": list(_rgba(_outcome_colour(ep))), "pixels": 3})
        camera = camera_spec((w / 2, d / 2 + 0.04 * d, 0), 1.02 * max(w, d), 90, -70)
        return _spec(camera, geoms, trails, arrays, [0.3, 0.55])  # the push MJCF has no light of its own

    def where(self, ep, step, k, n):
        return f"push {min(k + 1, n) if n else 0}/{n}"


class ArmDrawing(Drawing):
    """The two-link arm: its joint angles (q1, q2), the hazard disc, the goal and the end-effector's trail."""

    name = "two_link"
    view = ArmView
    outcome_text = {"success": "reached the goal", "failed": "entered the hazard", "timeout": "out of steps"}

    def mj_model(self, ep):
        return mujoco.MjModel.from_xml_path(str(TWO_LINK_XML))

    def qpos(self, ep, states):
        return states[:, :2]

    def scene(self, ep, states):
        geoms, ex = [], ep.extras
        l1, l2 = LINK_LENGTHS
        q1, q12 = states[:, 0], states[:, 0] + states[:, 1]
        ee = np.stack([l1 * np.cos(q1) + l2 * np.cos(q12), l1 * np.sin(q1) + l2 * np.sin(q12), np.zeros_like(q1)], -1)
        if "goal" in ex:
            geoms.append({"type": "sphere", "size": [0.03, 0, 0], "pos": [*ex["goal"][:2], 0.0], "rgba": [0.1, 0.8, 0.1, 1]})
        trails = [{"points": "trail", "rgba": list(_rgba(_outcome_colour(ep))), "pixels": 3}]
        return _spec(camera_spec((0.2, 0, 0), 2.7, 90, -70), geoms, trails, {"trail": ee}, [0.05, 0.25])


class SpringDrawing(Drawing):
    """An impedance trial: the Cartesian effector's slides (its site position), the reference and the springs'
    anchors, from above and from the side."""

    name = "impedance"
    view = SpringView
    wide = True

    def mj_model(self, ep):
        return make_task(ep.meta.get("task", "spring"), ep.meta.get("ee", "cartesian")).plant.mj_model

    def qpos(self, ep, states):
        if ep.meta.get("ee", "cartesian") != "cartesian":
            raise ValueError(f"the {ep.meta.get('ee')} effector's joint angles are not in its log (only the site "
                             "position): draw it top-down")
        return states[:, :3]

    def scene(self, ep, states):
        ex = ep.extras
        geoms = [{"type": "box", "size": [0.3, 0.3, 0.004], "pos": [0, 0, -0.004], "rgba": [0.75, 0.75, 0.7, 1]}]
        trails, arrays = [], {}
        if "reference" in ex:
            arrays["reference"] = ex["reference"]
            trails.append({"points": "reference", "rgba": [0.9, 0.15, 0.1, 0.9], "pixels": 2, "static": True})
        arrays["trail"] = states[:, :3]
        trails.append({"points": "trail", "rgba": [0.1, 0.3, 0.9, 1], "pixels": 2.5})
        top = states[:, 2].max()
        return _spec(camera_spec((0, 0, 0.55 * top), 1.0, 135, -18), geoms, trails, arrays, [0.15, 0.5])


DRAWINGS: dict[str, Drawing] = {d.name: d for d in (PushDrawing(), ArmDrawing(), SpringDrawing())}
"""World name (`Episode.world`) -> its drawing."""
