"""Per-step plots of an episode of any task (gymnax or a user's): each recorded
field, the action and the reward with the running return."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from neatq_jax.report import style
from neatq_jax.report.document import Figure
from neatq_jax.report.rundata import Trace

MAX_PANELS = 8  # fields beyond this share the last panel


def trace_figure(trace: Trace, action_names: list[str], title: str, out: Path,
                 name: str) -> Figure:
    """One panel per recorded field (up to 8), then the action and the reward."""
    fields = [k for k in trace.columns if k not in ("t", "action", "reward")]
    groups = [[f] for f in fields[:MAX_PANELS - 1]]
    if fields[MAX_PANELS - 1:]:
        groups.append(fields[MAX_PANELS - 1:])
    n = len(groups) + 2
    fig, axes = style.figure((9.0, 1.2 * n + 0.8), n, 1, sharex=True,
                             layout="constrained", squeeze=False)
    axes = axes[:, 0]
    t = trace["t"]
    dot = "." if t.size < 50 else None  # short episodes: show each step
    for ax, group in zip(axes, groups, strict=False):
        for f in group:
            ax.plot(t, trace[f], lw=1, marker=dot, label=f)
        ax.set_ylabel(group[0] if len(group) == 1 else "value", fontsize=8)
        if len(group) > 1:
            ax.legend(fontsize=6, ncol=4)
    ax_a, ax_r = axes[-2], axes[-1]
    ax_a.step(t, trace["action"], where="post", lw=1, color="k")
    actions = np.unique(trace["action"]).astype(int)
    ax_a.set_yticks(actions, [action_names[a] if 0 <= a < len(action_names)
                              else str(a) for a in actions], fontsize=7)
    ax_a.set_ylabel("action", fontsize=8)
    ax_r.plot(t, trace["reward"], lw=1, marker=dot, color=style.BEST, label="reward")
    twin = ax_r.twinx()
    twin.plot(t, np.cumsum(trace["reward"]), lw=1, color=style.MEAN, label="return")
    twin.set_ylabel("return so far", fontsize=8)
    ax_r.set_ylabel("reward", fontsize=8)
    ax_r.set_xlabel("t (the task's time per step)")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].set_title(title, fontsize=10)
    return Figure(style.save(fig, out, name),
                  f"The {trace.key} episode step by step: the recorded fields, the "
                  "action taken and the reward (orange: the return so far).")
