"""An animated GIF of a walker episode, drawn with Pillow (fast: no matplotlib per
frame). One frame every :data:`FRAME_S` of simulated time, shown for as long, so
the GIF plays in real time when that is a whole number of the GIF's 10 ms ticks
(it is at the thesis' dt = 5 ms); otherwise the caption states the speed factor.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from neatq_jax.report.document import Figure
from neatq_jax.report.rundata import Trace
from neatq_jax.report.walker import Pose

FRAME_S = 0.05  # simulated seconds per frame (20 frames per second)
WIDTH, MIN_HEIGHT, MAX_HEIGHT, MARGIN = 720, 150, 360, 24
# Palette: background, text, ground, stance leg, swing leg, torso, strike, ticks
PALETTE = [(255, 255, 255), (30, 30, 30), (90, 90, 90), (214, 39, 40), (44, 160, 44),
           (31, 119, 180), (255, 127, 14), (190, 190, 190)]
BG, TEXT, GROUND, STANCE, SWING, TORSO, STRIKE, TICK = range(8)


def frame_steps(dt: float) -> int:
    """Simulation steps per frame: the nearest whole number to FRAME_S / dt."""
    return max(1, round(FRAME_S / dt))


def frame_rows(steps: int, dt: float) -> np.ndarray:
    """The trace rows shown: 0, k, 2k, ... (k = :func:`frame_steps`), ``[F]`` with
    F = ceil(steps / k)."""
    return np.arange(0, steps, frame_steps(dt))


def playback(dt: float) -> tuple[int, float]:
    """(GIF frame duration in ms, playback speed as a multiple of real time)."""
    sim_ms = frame_steps(dt) * dt * 1000.0
    shown = max(10, 10 * round(sim_ms / 10))  # GIFs count in 10 ms ticks
    return shown, sim_ms / shown


class _Canvas:
    """World metres → pixels, fixed over the whole episode."""

    def __init__(self, pose: Pose):
        x0, x1, y0, y1 = pose.extent()
        x0, x1 = x0 - 0.25, max(x1 + 0.25, x0 + 2.5)
        y0 = min(y0, -math.tan(pose.slope) * x1, -math.tan(pose.slope) * x0, 0.0)
        y0, y1 = y0 - 0.05, y1 + 0.1
        self.scale = (WIDTH - 2 * MARGIN) / (x1 - x0)
        height = (y1 - y0) * self.scale + 2 * MARGIN
        if height > MAX_HEIGHT:
            self.scale = (MAX_HEIGHT - 2 * MARGIN) / (y1 - y0)
        self.height = int(min(max(height, MIN_HEIGHT), MAX_HEIGHT))
        self.x0, self.y1, self.slope = x0, y1, pose.slope

    def px(self, p: np.ndarray) -> tuple[float, float]:
        """Pixel coordinates of a world point ``[2]``."""
        return (MARGIN + (p[0] - self.x0) * self.scale,
                MARGIN + (self.y1 - p[1]) * self.scale)

    def background(self, font: ImageFont.ImageFont) -> Image.Image:
        """Ground line with a tick and label every metre."""
        img = Image.new("P", (WIDTH, self.height), BG)
        img.putpalette([c for rgb in PALETTE for c in rgb])
        draw = ImageDraw.Draw(img)
        fall = -math.tan(self.slope)
        x_end = self.x0 + (WIDTH - 2 * MARGIN) / self.scale
        draw.line([self.px(np.array([x, fall * x])) for x in (self.x0, x_end)],
                  fill=GROUND, width=2)
        for m in range(math.ceil(self.x0), math.floor(x_end) + 1):
            x, y = self.px(np.array([m, fall * m]))
            draw.line([(x, y), (x, y + 5)], fill=TICK, width=1)
            draw.text((x + 2, y + 3), f"{m} m", fill=TICK, font=font)
        return img


def _font() -> ImageFont.ImageFont:
    try:
        return ImageFont.load_default(size=13)
    except TypeError:  # Pillow without FreeType sizes
        return ImageFont.load_default()


def _diamond(draw: ImageDraw.ImageDraw, x: float, y: float, r: float = 4) -> None:
    draw.polygon([(x, y - r), (x + r, y), (x, y + r), (x - r, y)], fill=STRIKE,
                 outline=TEXT)


def walker_gif(trace: Trace, pose: Pose, dt: float, out: Path, name: str) -> Figure:
    """The episode as a GIF: legs, torso, ground, the strikes so far, the time."""
    canvas, font = _Canvas(pose), _font()
    base = canvas.background(font)
    rows = frame_rows(trace.steps, dt)
    hits = np.flatnonzero(trace["strike"] > 0.5)
    ms, speed = playback(dt)
    frames = []
    for i in rows:
        img = base.copy()
        draw = ImageDraw.Draw(img)
        for j in hits[hits <= i]:
            _diamond(draw, *canvas.px(pose.stance_foot[j]))
        hip = canvas.px(pose.hip[i])
        draw.line([canvas.px(pose.stance_foot[i]), hip], fill=STANCE, width=4)
        draw.line([hip, canvas.px(pose.swing_foot[i])], fill=SWING, width=4)
        draw.line([hip, canvas.px(pose.torso_top[i])], fill=TORSO, width=5)
        draw.ellipse([hip[0] - 4, hip[1] - 4, hip[0] + 4, hip[1] + 4], fill=TEXT)
        label = (f"{trace.key} episode   t = {trace['t'][i]:5.2f} s   heel strikes "
                 f"{int((hits <= i).sum())}   " + ("real time" if abs(speed - 1) < 1e-6
                                                  else f"{speed:.3g}x real time"))
        draw.text((MARGIN, 4), label, fill=TEXT, font=font)
        frames.append(img)
    frames[0].save(out / name, save_all=True, append_images=frames[1:], duration=ms,
                   loop=0, optimize=False)
    pace = "in real time" if abs(speed - 1) < 1e-6 else f"at {speed:.3g}× real time"
    return Figure(name, f"The {trace.key} episode animated {pace} ({len(frames)} "
                        f"frames, one per {frame_steps(dt) * dt * 1000:g} ms of "
                        "simulation): stance leg red, swing leg green, torso blue, "
                        "heel strikes orange, in world coordinates.")
