"""The network of ``solution.json`` drawn with matplotlib (Figs 4.2, 5.2), and as
``solution.dot`` for users who have graphviz.

Inputs (and the bias) sit on the left, outputs on the right, hidden nodes in
between by their longest feed-forward path from an input. Edge colour is the weight's
sign and size (blue negative, red positive, as the thesis), width its size;
links that run back (recurrent ones, or links out of an output) bow as arcs,
self-loops are small circles, disabled genes are
thin dashed grey lines.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from matplotlib import colors as mcolors
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, FancyArrowPatch

from neatq_jax import config as C
from neatq_jax.genome import KIND_BIAS, KIND_HIDDEN, KIND_INPUT, KIND_OUTPUT
from neatq_jax.report import style

NODE_COLOURS = {KIND_INPUT: "#c7e9c0", KIND_BIAS: "#d9d9d9", KIND_OUTPUT: "#fdd0a2",
                KIND_HIDDEN: "#ffffff"}
# Blue negative, red positive (as the thesis), pale near zero but never white:
# the sign of a small weight stays visible; the scale is the network's largest.
WEIGHTS = mcolors.LinearSegmentedColormap.from_list(
    "weights", [(0.0, "#08306b"), (0.5, "#9ecae1"), (0.5, "#fcbba1"), (1.0, "#67000d")])


@dataclasses.dataclass(frozen=True)
class Gene:
    """One connection gene."""

    innovation: int
    src: int
    dst: int
    weight: float
    enabled: bool


@dataclasses.dataclass
class Net:
    """The nodes (id → kind, name) and genes of a saved network."""

    kinds: dict[int, int]
    names: dict[int, str]
    genes: list[Gene]

    def of_kind(self, *kinds: int) -> list[int]:
        """Node ids of the given kinds, in id order."""
        return sorted(i for i, k in self.kinds.items() if k in kinds)


def parse_network(data: dict[str, Any], where: str) -> Net:
    """The nodes and genes of a ``solution.json`` dict, checked (one-line errors)."""
    nodes, genes = data.get("nodes"), data.get("genes")
    if not isinstance(nodes, list) or not isinstance(genes, list):
        raise C.ConfigError(f"{where}: needs lists 'nodes' and 'genes'")
    kinds, names = {}, {}
    try:
        for node in nodes:
            ident, kind = int(node["id"]), int(node["kind"])
            if kind not in NODE_COLOURS:
                raise ValueError(f"node {ident} has unknown kind {kind}")
            kinds[ident] = kind
            names[ident] = str(node.get("name", f"h{ident}"))
        parsed = [Gene(int(g["innovation"]), int(g["from"]), int(g["to"]),
                       float(g["weight"]), bool(g["enabled"])) for g in genes]
    except (KeyError, TypeError, ValueError) as err:
        raise C.ConfigError(f"{where}: malformed node or gene ({err})") from None
    for g in parsed:
        if g.src not in kinds or g.dst not in kinds:
            raise C.ConfigError(f"{where}: gene {g.innovation} links a node that "
                                "is not listed")
    return Net(kinds, names, parsed)


def _back_links(net: Net) -> set[tuple[int, int]]:
    """Enabled links (src, dst) that close a cycle in a depth-first walk from the
    inputs and the bias, older genes first: without them the links form a DAG."""
    out: dict[int, list[int]] = {}
    for g in sorted(net.genes, key=lambda g: g.innovation):
        if g.enabled:
            out.setdefault(g.src, []).append(g.dst)
    back, done, active = set(), set(), set()

    def walk(node: int) -> None:
        active.add(node)
        for nxt in out.get(node, ()):
            if nxt in active:
                back.add((node, nxt))
            elif nxt not in done:
                walk(nxt)
        active.discard(node)
        done.add(node)

    for start in net.of_kind(KIND_INPUT, KIND_BIAS) + sorted(net.kinds):
        if start not in done:
            walk(start)
    return back


def _depths(net: Net) -> dict[int, int]:
    """Hidden node → the most links on a path to it from an input, over the
    enabled links but the back links (so every other link between hidden nodes
    runs left to right); 1 for a hidden node no input reaches."""
    back = _back_links(net)
    forward = [(g.src, g.dst) for g in net.genes if g.enabled
               and (g.src, g.dst) not in back and net.kinds[g.dst] == KIND_HIDDEN]
    depth = dict.fromkeys(net.of_kind(KIND_INPUT, KIND_BIAS), 0)
    for _ in net.of_kind(KIND_HIDDEN):  # longest paths in a DAG: |H| rounds suffice
        for a, b in forward:
            if a in depth and depth.get(b, -1) < depth[a] + 1:
                depth[b] = depth[a] + 1
    return {h: depth.get(h, 1) for h in net.of_kind(KIND_HIDDEN)}


def layout(net: Net) -> dict[int, tuple[float, float]]:
    """Node id → (x, y): inputs at x = 0, outputs at x = 1, hidden between."""
    depth = _depths(net)
    deepest = max(depth.values(), default=0)
    columns = {0.0: net.of_kind(KIND_INPUT) + net.of_kind(KIND_BIAS),
               1.0: net.of_kind(KIND_OUTPUT)}
    for h, d in sorted(depth.items()):
        columns.setdefault(d / (deepest + 1), []).append(h)
    pos = {}
    for x, ids in columns.items():
        ys = np.linspace(1.0, 0.0, len(ids) + 2)[1:-1]
        pos.update({i: (x, float(y)) for i, y in zip(ids, ys, strict=True)})
    return pos


def _weight_scale(net: Net) -> float:
    """The largest |weight| of an enabled gene (the colour scale's end)."""
    return max([abs(g.weight) for g in net.genes if g.enabled] + [1e-6])


def _edge(ax: Any, g: Gene, pos: dict, colour: Any, width: float) -> None:
    """One gene: a self-loop circle, an arc if it runs back, else a straight arrow."""
    (x0, y0), (x1, y1) = pos[g.src], pos[g.dst]
    style_kw = dict(color=colour, lw=width, ls="-" if g.enabled else "--",
                    alpha=0.9 if g.enabled else 0.6, zorder=1 if g.enabled else 0)
    if g.src == g.dst:
        ax.add_patch(Circle((x0 + 0.025, y0 + 0.035), 0.03, fill=False, **style_kw))
        return
    back = x1 <= x0
    arrow = FancyArrowPatch(
        (x0, y0), (x1, y1), arrowstyle="-|>", mutation_scale=8, shrinkA=9,
        shrinkB=9, connectionstyle=f"arc3,rad={0.45 if back else 0.04}",
        **style_kw)
    ax.add_patch(arrow)


def draw_network(net: Net, title: str) -> Any:
    """A figure of the network (see the module docstring)."""
    pos = layout(net)
    tallest = max(len(net.of_kind(KIND_INPUT, KIND_BIAS)),
                  len(net.of_kind(KIND_OUTPUT)), len(net.of_kind(KIND_HIDDEN)))
    height = max(4.0, 0.42 * tallest + 1.6)
    fig = style.blank((9.0, height))
    ax = fig.add_axes((0.0, 0.6 / height, 0.86, 1 - 1.0 / height))
    scale = _weight_scale(net)
    norm, cmap = mcolors.Normalize(-scale, scale), WEIGHTS
    for g in sorted(net.genes, key=lambda g: (g.enabled, abs(g.weight))):
        colour = cmap(norm(g.weight)) if g.enabled else "0.6"
        width = 0.6 + 2.4 * abs(g.weight) / scale if g.enabled else 0.6
        _edge(ax, g, pos, colour, width)
    for ident, (x, y) in pos.items():
        kind = net.kinds[ident]
        ax.add_patch(Circle((x, y), 0.022, facecolor=NODE_COLOURS[kind],
                            edgecolor="k", lw=0.8, zorder=3))
        label = f"{net.names[ident]} [{ident}]"
        if kind in (KIND_INPUT, KIND_BIAS):
            ax.text(x - 0.04, y, label, ha="right", va="center", fontsize=8)
        elif kind == KIND_OUTPUT:
            ax.text(x + 0.04, y, label, ha="left", va="center", fontsize=8)
        else:
            ax.text(x, y - 0.05, label, ha="center", va="top", fontsize=8)
    ax.set_xlim(-0.5, 1.5)
    ax.set_ylim(-0.06, 1.06)
    ax.set_aspect("auto")
    ax.axis("off")
    ax.set_title(title, fontsize=10)
    cax = fig.add_axes((0.88, 0.25, 0.015, 0.5))
    bar = fig.colorbar(style.mappable(norm, cmap), cax=cax)
    bar.set_label("connection weight")
    ax.legend(handles=[
        Line2D([], [], color="0.3", lw=1.5, label="connection (colour, width: weight)"),
        Line2D([], [], color="0.6", lw=0.8, ls="--", label="disabled gene"),
        Line2D([], [], color="0.3", lw=0, marker="$\\frown$", markersize=10,
               label="arc: a link that runs back, circle: self-loop"),
    ], loc="lower center", bbox_to_anchor=(0.5, 0.0), ncol=3, fontsize=7,
        frameon=False, bbox_transform=fig.transFigure)
    return fig


def to_dot(net: Net, title: str) -> str:
    """The network as graphviz DOT text (``dot -Tpng solution.dot``)."""
    scale = _weight_scale(net)
    norm, cmap = mcolors.Normalize(-scale, scale), WEIGHTS
    lines = ["digraph network {", f'  label="{_dot_text(title)}";', "  rankdir=LR;",
             "  node [shape=circle, style=filled, fontsize=10];"]
    groups = ((KIND_INPUT, KIND_BIAS), (KIND_HIDDEN,), (KIND_OUTPUT,))
    for kinds in groups:
        rank = "  { rank=same; " if kinds != (KIND_HIDDEN,) else "  { "
        nodes = " ".join(
            f'n{i} [label="{_dot_text(net.names[i])}\\n[{i}]", '
            f'fillcolor="{NODE_COLOURS[net.kinds[i]]}"];' for i in net.of_kind(*kinds))
        lines.append(rank + nodes + " }")
    for g in net.genes:
        if g.enabled:
            attrs = (f'color="{mcolors.to_hex(cmap(norm(g.weight)))}", penwidth='
                     f'{0.6 + 2.4 * abs(g.weight) / scale:.2f}, label="{g.weight:.3g}"')
        else:
            attrs = 'color="gray", style=dashed, label="disabled"'
        lines.append(f"  n{g.src} -> n{g.dst} [{attrs}];")
    return "\n".join([*lines, "}"]) + "\n"


def _dot_text(text: str) -> str:
    return text.replace("\\", "\\\\").replace('"', '\\"')


def network_title(run_network: dict[str, Any], net: Net) -> str:
    """``kind of network, generation, hidden nodes, enabled connections``."""
    hidden = len(net.of_kind(KIND_HIDDEN))
    enabled = sum(g.enabled for g in net.genes)
    what = "solution" if run_network.get("solved") else "best network (unsolved run)"
    gen = run_network.get("generation")
    return (f"{what}, generation {gen if gen is not None else '–'}: {hidden} hidden, "
            f"{enabled} enabled connections")
