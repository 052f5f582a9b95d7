"""Plain-JSON form of a single padded genome (active nodes and used genes only)."""

from __future__ import annotations

from typing import Any

import jax
import numpy as np

from neatq_jax.genome.layout import KIND_HIDDEN, Genome, make_genome
from neatq_jax.genome.params import NeatParams


def genome_to_json(genome: Genome) -> dict[str, Any]:
    """A single genome as plain lists (active nodes and used genes only)."""
    g = jax.tree.map(np.asarray, genome)
    nodes = np.flatnonzero(g.node_active)
    genes = np.flatnonzero(g.conn_used)
    return {
        "nodes": [
            {"id": int(g.node_id[s]), "kind": int(g.node_kind[s])} for s in nodes
        ],
        "genes": [
            {
                "innovation": int(g.conn_innov[c]),
                "from": int(g.node_id[g.conn_src[c]]),
                "to": int(g.node_id[g.conn_dst[c]]),
                "weight": float(g.conn_weight[c]),
                "enabled": bool(g.conn_enabled[c]),
            }
            for c in genes
        ],
    }


def genome_from_json(data: dict[str, Any], params: NeatParams) -> Genome:
    """Inverse of `genome_to_json`."""
    hidden = [n["id"] for n in data["nodes"] if n["kind"] == KIND_HIDDEN]
    genes = [
        (g["innovation"], g["from"], g["to"], g["weight"], g["enabled"])
        for g in data["genes"]
    ]
    return make_genome(params, hidden, genes)
