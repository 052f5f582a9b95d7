"""Plain-JSON form of a single padded genome (active nodes and used genes only).

``genome_to_json`` writes every node with its kind (and a name, when given) and
every connection gene with its innovation, endpoints (global node ids), weight
and enabled flag. ``genome_from_json`` reads it back into the padded layout and
raises :class:`GenomeError` (one line) on anything malformed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import jax
import numpy as np

from neatq_jax.genome.layout import (
    KIND_BIAS,
    KIND_HIDDEN,
    KIND_INPUT,
    KIND_OUTPUT,
    Genome,
    fixed_nodes,
    make_genome,
)
from neatq_jax.genome.params import NeatParams

KIND_NAMES = {KIND_INPUT: "input", KIND_BIAS: "bias", KIND_OUTPUT: "output",
              KIND_HIDDEN: "hidden"}


class GenomeError(ValueError):
    """A genome file that cannot be read; the message is one line."""


def node_names(params: NeatParams, inputs: Sequence[str] = (),
               outputs: Sequence[str] = ()) -> dict[int, str]:
    """Names of the fixed node ids: the given input and output names, or
    ``in0``…, ``bias``, ``out0``…"""
    names = {i: (inputs[i] if i < len(inputs) else f"in{i}")
             for i in range(params.n_inputs)}
    names[params.n_inputs] = "bias"
    for j in range(params.n_outputs):
        names[params.n_inputs + 1 + j] = outputs[j] if j < len(outputs) else f"out{j}"
    return names


def genome_to_json(genome: Genome, names: dict[int, str] | None = None
                   ) -> dict[str, Any]:
    """A single genome as plain lists; ``names`` maps node ids to names."""
    g = jax.tree.map(np.asarray, genome)
    names = names or {}
    nodes = []
    for s in np.flatnonzero(g.node_active):
        ident, kind = int(g.node_id[s]), int(g.node_kind[s])
        node = {"id": ident, "kind": kind, "kind_name": KIND_NAMES.get(kind, "?")}
        node["name"] = names.get(ident, f"h{ident}")
        nodes.append(node)
    genes = [
        {
            "innovation": int(g.conn_innov[c]),
            "from": int(g.node_id[g.conn_src[c]]),
            "to": int(g.node_id[g.conn_dst[c]]),
            "weight": float(g.conn_weight[c]),
            "enabled": bool(g.conn_enabled[c]),
        }
        for c in np.flatnonzero(g.conn_used)
    ]
    return {"nodes": nodes, "genes": genes}


_ID_LIMIT = 2**31 - 1  # ids and innovations are int32 (INNOV_UNUSED marks none)
_F32_MAX = float(np.finfo(np.float32).max)
_KIND_TEXT = {int: "an integer", float: "a finite float32 number",
              bool: "true or false"}


def _field(item: Any, key: str, kind: type, where: str) -> Any:
    """``item[key]``, checked to be a ``kind`` (ints: in [0, 2³¹ − 1); floats:
    finite float32)."""
    if not isinstance(item, dict) or key not in item:
        raise GenomeError(f"{where}: missing {key!r}")
    value = item[key]
    ok = isinstance(value, kind) and not (kind is not bool and isinstance(value, bool))
    if kind is float:
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        ok = ok and math.isfinite(value) and abs(value) <= _F32_MAX
    if not ok:
        raise GenomeError(f"{where}: {key!r} must be {_KIND_TEXT[kind]}, got "
                          f"{value!r}")
    if kind is int and not 0 <= value < _ID_LIMIT:
        raise GenomeError(f"{where}: {key!r} must be in [0, {_ID_LIMIT}), got "
                          f"{value!r}")
    return value


def _node_kinds(nodes: list[Any], params: NeatParams) -> dict[int, int]:
    """Node id → kind of a genome's node list, checked against the task's fixed
    nodes (inputs, bias, outputs are ids 0..n_fixed − 1, in that order)."""
    fixed_ids, fixed_kinds = fixed_nodes(params)
    expected = {int(i): int(k) for i, k in zip(fixed_ids[: params.n_fixed],
                                                 fixed_kinds[: params.n_fixed],
                                                 strict=True)}
    kinds: dict[int, int] = {}
    for i, node in enumerate(nodes):
        where = f"nodes[{i}]"
        ident, kind = _field(node, "id", int, where), _field(node, "kind", int, where)
        if kind not in KIND_NAMES:
            names = ", ".join(f"{k} {v}" for k, v in sorted(KIND_NAMES.items()))
            raise GenomeError(f"{where}: kind {kind} is none of {names}")
        if ident in kinds:
            raise GenomeError(f"{where}: node {ident} is listed twice")
        want = expected.get(ident, KIND_HIDDEN)
        if kind != want:
            raise GenomeError(
                f"{where}: node {ident} is {KIND_NAMES[kind]}, but for this task it "
                f"must be {KIND_NAMES[want]} (inputs, bias and outputs are ids "
                f"0..{params.n_fixed - 1})")
        kinds[ident] = kind
    missing = [i for i in range(params.n_fixed) if i not in kinds]
    if missing:
        raise GenomeError(f"lacks fixed node {missing[0]} (inputs, bias and outputs "
                          f"are ids 0..{params.n_fixed - 1} for this task)")
    return kinds


def _gene_rows(genes: list[Any], kinds: dict[int, int]
               ) -> list[tuple[int, int, int, float, bool]]:
    """(innovation, from, to, weight, enabled) of each gene, checked."""
    rows = []
    for i, g in enumerate(genes):
        where = f"genes[{i}]"
        src, dst = _field(g, "from", int, where), _field(g, "to", int, where)
        for end in (src, dst):
            if end not in kinds:
                raise GenomeError(f"{where} names node {end}, which is not listed")
        rows.append((_field(g, "innovation", int, where), src, dst,
                     float(_field(g, "weight", float, where)),
                     _field(g, "enabled", bool, where)))
    if len({r[0] for r in rows}) != len(rows):
        raise GenomeError("two genes share an innovation number")
    return rows


def genome_from_json(data: Any, params: NeatParams) -> Genome:
    """Inverse of :func:`genome_to_json`; malformed data raises GenomeError."""
    if not isinstance(data, dict):
        raise GenomeError("not a JSON object")
    nodes, genes = data.get("nodes"), data.get("genes")
    if not isinstance(nodes, list) or not isinstance(genes, list):
        raise GenomeError("needs lists 'nodes' and 'genes'")
    kinds = _node_kinds(nodes, params)
    hidden = [i for i, k in kinds.items() if k == KIND_HIDDEN]
    if params.n_fixed + len(hidden) > params.n_max:
        raise GenomeError(f"{len(hidden)} hidden nodes do not fit n_max = "
                          f"{params.n_max}")
    if len(genes) > params.c_max:
        raise GenomeError(f"{len(genes)} genes do not fit c_max = {params.c_max}")
    return make_genome(params, hidden, _gene_rows(genes, kinds))  # sorts genes
