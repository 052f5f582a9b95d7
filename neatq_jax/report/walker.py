"""Walker figures of one episode (thesis ch. 5): the filtered torques (Fig 5.4),
the three angles (Fig 5.5a), the torso against the legs' mid-angle (Fig 5.7)
and a stick-figure filmstrip in world coordinates.

World coordinates: the trace's stance foot sits at x = ``stance_x`` on the
ground; :func:`neatq_jax.physics.walker.points` gives the hip, swing foot and
torso relative to it. On a slope β the ground frame is rotated by −β, so the
ground falls to the right for β > 0 (downhill in +x).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.colors import Normalize

from neatq_jax.physics import walker as phys
from neatq_jax.report import style
from neatq_jax.report.document import Figure
from neatq_jax.report.rundata import Trace

STATE = ("theta1", "theta2", "theta3", "dtheta1", "dtheta2", "dtheta3", "T3", "T2")
ZOOM_S = 3.0  # seconds shown in the zoomed panel of Fig 5.4


@dataclasses.dataclass
class Pose:
    """World positions ``[T, 2]`` (x along, y up) of the walker's joints."""

    stance_foot: np.ndarray
    hip: np.ndarray
    swing_foot: np.ndarray
    torso_top: np.ndarray
    slope: float = 0.0  # ground slope β [rad]: the ground is Y = −tan(β) X

    def extent(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) over the episode."""
        pts = np.concatenate([self.stance_foot, self.hip, self.swing_foot,
                              self.torso_top])
        return (float(pts[:, 0].min()), float(pts[:, 0].max()),
                float(pts[:, 1].min()), float(pts[:, 1].max()))


@jax.jit
def _points(states: jax.Array, params: phys.WalkerParams) -> phys.WalkerPoints:
    return jax.vmap(lambda s: phys.points(s, params))(states)


def poses(trace: Trace, params: phys.WalkerParams) -> Pose:
    """The episode's joints in world coordinates (module docstring)."""
    states = np.column_stack([trace[k] for k in STATE])
    pts = jax.device_get(_points(jnp.asarray(states, jnp.float32), params))
    offset = np.column_stack([trace["stance_x"], np.zeros(trace.steps)])
    c, s = math.cos(params.slope), math.sin(params.slope)
    rot = np.array([[c, -s], [s, c]])  # (x, y) → world (X, Y) on slope β

    def world(p: Any) -> np.ndarray:
        return (np.asarray(p, np.float64) + offset) @ rot

    return Pose(world(pts.stance_foot), world(pts.hip), world(pts.swing_foot),
                world(pts.torso_top), float(params.slope))


def strike_times(trace: Trace) -> np.ndarray:
    """Times [s] of the heel strikes ``[K]``."""
    return trace["t"][trace["strike"] > 0.5]


def _torque_panel(ax: Any, lanes: Any, trace: Trace, rows: np.ndarray,
                  params: phys.WalkerParams) -> None:
    """Normalised torques on ``ax``; the activations as two lanes on ``lanes``."""
    t = trace["t"][rows]
    ax.plot(t, trace["T3"][rows] / params.T3max, color=style.TORSO, lw=1.1,
            label="torso torque T3 / T3max")
    ax.plot(t, trace["T2"][rows] / params.T2max, color=style.SWING, lw=1.1,
            label="swing torque T2 / T2max")
    for axis in (ax, lanes):
        for k, ts in enumerate(t[trace["strike"][rows] > 0.5]):
            axis.axvline(ts, color=style.STRIKE, lw=0.7, alpha=0.6,
                         label="heel strike" if k == 0 and axis is ax else None)
    for centre, key, colour in ((1.0, "u_torso", style.TORSO),
                                (0.0, "u_swing", style.SWING)):
        lanes.step(t, centre + 0.4 * trace[key][rows], where="post", color=colour,
                   lw=0.8)
    lanes.set_yticks([1.0, 0.0], ["u_torso", "u_swing"], fontsize=7)
    lanes.set_ylim(-0.55, 1.55)
    ax.set_ylim(-1.1, 1.1)
    ax.set_ylabel("torque / maximum")
    ax.grid(alpha=0.3)
    ax.tick_params(labelbottom=False)
    for axis in (ax, lanes):
        axis.set_xlim(t[0], t[-1])


def torques_figure(trace: Trace, params: phys.WalkerParams, title: str, out: Path,
                   name: str) -> Figure:
    """T3/T3max and T2/T2max with the activations u_torso, u_swing (Fig 5.4):
    (a) the whole episode, (b) its last few seconds (episodes over 6 s)."""
    t = trace["t"]
    windows = [np.ones(t.size, bool)]
    if t[-1] > 2 * ZOOM_S:
        windows.append(t >= t[-1] - ZOOM_S)
    fig, axes = style.figure((9.0, 3.9 * len(windows)), 2 * len(windows), 1,
                             layout="constrained", sharex=False,
                             height_ratios=[3, 1] * len(windows))
    for k, rows in enumerate(windows):
        ax, lanes = axes[2 * k], axes[2 * k + 1]
        _torque_panel(ax, lanes, trace, rows, params)
        part = f"({'ab'[k]}) " if len(windows) > 1 else ""
        ax.set_title(part + (title if k == 0 else f"the last {ZOOM_S:g} s"),
                     fontsize=10)
        lanes.set_xlabel("time t [s]")
    axes[0].legend(fontsize=7, ncol=3, loc="lower left")
    caption = (f"Filtered control torques normalised by their maxima (T3max = "
               f"{params.T3max:g} N m, T2max = {params.T2max:g} N m), the "
               "activations u ∈ {−1, 0, 1} of the chosen actions below them, and the "
               "heel strikes" + (f"; (b) the last {ZOOM_S:g} s." if len(windows) > 1
                                else "."))
    return Figure(style.save(fig, out, name), caption)


def _angle_axes(ax: Any, title: str, legend: str) -> None:
    """Labels, grid and legend of an angles-over-time plot."""
    ax.set_xlabel("time t [s]")
    ax.set_ylabel("angle from +x [rad]")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=3, loc=legend)


def angles_figure(trace: Trace, title: str, out: Path, name: str) -> Figure:
    """Stance (red), swing (green) and torso (blue) angles over time (Fig 5.5a)."""
    fig, ax = style.figure(layout="constrained")
    t = trace["t"]
    ax.plot(t, trace["theta1"], color=style.STANCE, lw=1, label="stance leg θ1")
    ax.plot(t, trace["theta2"], color=style.SWING, lw=1, label="swing leg θ2")
    ax.plot(t, trace["theta3"], color=style.TORSO, lw=1, label="torso θ3")
    _angle_axes(ax, title, "center right")
    return Figure(style.save(fig, out, name),
                  "Stance leg (red), swing leg (green) and torso (blue) angles, "
                  "measured from the +x axis (upright is π/2, the swing leg hangs at "
                  "3π/2). The leg angles jump at each heel strike, where the stance "
                  "leg becomes the swing leg.")


def midpoint(trace: Trace) -> np.ndarray:
    """The bisector of the hip angle as a torso angle, (θ1 + θ2 − π)/2 ``[T]``:
    where a torso midway between the legs would point (continuous at strikes)."""
    return (trace["theta1"] + trace["theta2"] - math.pi) / 2


def torso_midpoint_figure(trace: Trace, title: str, out: Path, name: str) -> Figure:
    """The torso angle against the legs' mid-point, strikes as diamonds (Fig 5.7)."""
    fig, ax = style.figure(layout="constrained")
    t, hits = trace["t"], trace["strike"] > 0.5
    ax.plot(t, midpoint(trace), color=style.MIDPOINT, lw=1,
            label="mid-point of the legs (θ1 + θ2 − π)/2")
    ax.plot(t, trace["theta3"], color=style.TORSO, lw=1, label="torso θ3")
    ax.plot(t[hits], trace["theta3"][hits], "D", color=style.STRIKE, ms=5,
            mec="k", mew=0.4, label="foot strike", ls="none")
    _angle_axes(ax, title, "best")
    return Figure(style.save(fig, out, name),
                  "The torso angle (blue) against the mid-point of the stance and "
                  "swing leg angles (maroon), i.e. where a torso bisecting the hip "
                  "angle would point; foot strikes are orange diamonds.")


def _snapshot_rows(pose: Pose, dt: float) -> np.ndarray:
    """Rows of the filmstrip: evenly spaced in time, about one per 12 cm the hip
    travels (at least 10, at most 80, at most one per step)."""
    steps = pose.hip.shape[0]
    travel = float(np.abs(np.diff(pose.hip[:, 0])).sum())
    count = int(np.clip(travel / 0.12, 10, 80))
    return np.arange(0, steps, max(1, steps // count))


def _strip_rows(x0: float, x1: float) -> list[tuple[float, float]]:
    """World x ranges of the filmstrip's rows: at most 5 m each, at most 4 rows."""
    width = max(x1 - x0, 1.6)
    n = min(4, math.ceil(width / 5.0))
    edges = x0 + width * np.arange(n + 1) / n
    return [(float(a) - 0.25, float(b) + 0.25) for a, b in zip(edges[:-1], edges[1:],
                                                               strict=True)]


def filmstrip_figure(trace: Trace, pose: Pose, dt: float, title: str, out: Path,
                     name: str) -> Figure:
    """Stick figures at evenly spaced times in world coordinates, coloured by time,
    on the ground with the foot strikes; a long walk wraps onto several rows."""
    rows = _snapshot_rows(pose, dt)
    x0, x1, y0, y1 = pose.extent()
    strips = _strip_rows(x0, x1)
    span = max(b - a for a, b in strips)
    height = y1 - min(y0, 0.0) + 0.3
    row_h = min(3.0, 10.4 * height / span)  # inches per row, aspect kept equal
    fig, axes = style.figure((min(12.0, row_h * span / height + 1.6),
                              row_h * len(strips) + 0.7), len(strips), 1,
                             layout="constrained", squeeze=False)
    cmap, end = style.cmap("viridis"), max(trace["t"][-1], 1e-9)
    for ax, (lo, hi) in zip(axes[:, 0], strips, strict=True):
        mine = rows[(pose.hip[rows, 0] >= lo) & (pose.hip[rows, 0] < hi)]
        segs = [seg for i in mine for seg in (
            [pose.stance_foot[i], pose.hip[i]], [pose.hip[i], pose.swing_foot[i]],
            [pose.hip[i], pose.torso_top[i]])]
        colours = np.repeat(cmap(trace["t"][mine] / end), 3, axis=0)
        ax.add_collection(LineCollection(segs, colors=colours, lw=1.2, alpha=0.9))
        _ground(ax, pose, trace, lo, hi)
        ax.set_aspect("equal")
        ax.set_xlim(lo, lo + span)
        ax.set_ylim(min(y0, 0.0) - 0.1, y1 + 0.1)
        ax.set_ylabel("y [m]")
    axes[0, 0].set_title(title, fontsize=10)
    axes[-1, 0].set_xlabel("x [m] (world)")
    bar = fig.colorbar(style.mappable(Normalize(0, end), cmap), ax=axes[:, 0],
                       pad=0.01)
    bar.set_label("t [s]")
    every = (rows[1] - rows[0]) * dt if rows.size > 1 else dt
    return Figure(style.save(fig, out, name),
                  f"The walker every {every:.3g} s in world coordinates (colour: "
                  "time), with the ground and the heel strikes (orange diamonds)"
                  + ("; the walk wraps onto one row per stretch of ground."
                     if len(strips) > 1 else "."))


def _ground(ax: Any, pose: Pose, trace: Trace, lo: float, hi: float) -> None:
    """The ground line (tilted on a slope) and the strikes' feet on it."""
    foot, fall = pose.stance_foot, -math.tan(pose.slope)
    ax.plot([lo, hi], [fall * lo, fall * hi], color="0.35", lw=1.5)
    hits = trace["strike"] > 0.5
    ax.plot(foot[hits, 0], foot[hits, 1], "D", color=style.STRIKE, ms=5, mec="k",
            mew=0.4, ls="none")
