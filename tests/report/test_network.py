"""The network drawing: inputs left, outputs right, hidden between; recurrent
links, self-loops and disabled genes each drawn their own way; the DOT file."""

import pytest
from matplotlib.patches import Circle, FancyArrowPatch

from neatq_jax import config as C
from neatq_jax.report import network

# x1, x2, bias, out, two hidden; a recurrent out → h4, a self-loop on h5 and a
# disabled gene x1 → out.
NET = {
    "nodes": [{"id": 0, "kind": 1, "name": "x1"}, {"id": 1, "kind": 1, "name": "x2"},
              {"id": 2, "kind": 4, "name": "bias"}, {"id": 3, "kind": 2, "name": "y"},
              {"id": 4, "kind": 3, "name": "h4"}, {"id": 5, "kind": 3, "name": "h5"}],
    "genes": [{"innovation": 0, "from": 0, "to": 3, "weight": 1.5, "enabled": False},
              {"innovation": 1, "from": 0, "to": 4, "weight": -2.0, "enabled": True},
              {"innovation": 2, "from": 4, "to": 5, "weight": 3.0, "enabled": True},
              {"innovation": 3, "from": 5, "to": 5, "weight": 0.5, "enabled": True},
              {"innovation": 4, "from": 5, "to": 3, "weight": 4.0, "enabled": True},
              {"innovation": 5, "from": 3, "to": 4, "weight": -1.0, "enabled": True}],
}


def test_layout_puts_hidden_nodes_between_by_depth():
    pos = network.layout(network.parse_network(NET, "net"))
    assert pos[0][0] == pos[1][0] == pos[2][0] == 0.0 and pos[3][0] == 1.0
    assert 0.0 < pos[4][0] < pos[5][0] < 1.0  # h4 one link from x1, h5 two


def test_a_feed_forward_link_between_hidden_nodes_runs_left_to_right():
    # h6 and h7 are both one link from an input, and h7 -> h6 is feed-forward: h6
    # must stand right of h7 and its link be drawn straight. The loop h8 <-> h9
    # keeps one straight link and one arc.
    nodes = [*NET["nodes"][:4], *({"id": i, "kind": 3} for i in (6, 7, 8, 9))]
    links = [(1, 6), (0, 7), (7, 6), (6, 3), (0, 8), (8, 9), (9, 8), (9, 3)]
    net = network.parse_network({"nodes": nodes, "genes": [
        {"innovation": i, "from": a, "to": b, "weight": 1.0, "enabled": True}
        for i, (a, b) in enumerate(links)]}, "net")
    pos = network.layout(net)
    assert 0.0 < pos[7][0] < pos[6][0] < 1.0 and pos[8][0] < pos[9][0]
    arrows = [p for p in network.draw_network(net, "t").axes[0].patches
              if isinstance(p, FancyArrowPatch)]
    bows = sorted(p.get_connectionstyle().rad for p in arrows)
    assert bows.count(0.45) == 1 and bows.count(0.04) == len(links) - 1


def test_drawing_shows_recurrence_self_loops_and_disabled_genes():
    fig = network.draw_network(network.parse_network(NET, "net"), "t")
    patches = fig.axes[0].patches
    arrows = [p for p in patches if isinstance(p, FancyArrowPatch)]
    loops = [p for p in patches if isinstance(p, Circle) and not p.get_fill()]
    assert len(arrows) == 5 and len(loops) == 1  # every gene but the self-loop
    styles = {p.get_connectionstyle().rad for p in arrows}
    assert max(styles) > 0.3  # the recurrent y → h4 bows as an arc
    assert sum(p.get_linestyle() == "--" for p in arrows) == 1  # the disabled gene


def test_dot_names_every_gene():
    dot = network.to_dot(network.parse_network(NET, "net"), "title")
    assert dot.startswith("digraph network {") and dot.rstrip().endswith("}")
    assert "n5 -> n5" in dot and "n3 -> n4" in dot
    assert 'n0 -> n3 [color="gray", style=dashed' in dot
    assert 'label="x1\\n[0]"' in dot


def test_a_gene_to_an_unlisted_node_is_a_one_line_error():
    bad = {**NET, "genes": [*NET["genes"], {"innovation": 9, "from": 0, "to": 77,
                                            "weight": 1.0, "enabled": True}]}
    with pytest.raises(C.ConfigError, match="gene 9 links a node that is not listed"):
        network.parse_network(bad, "net")
