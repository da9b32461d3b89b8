"""Saving and loading networks without pickle: weights in ``.npz``, architecture in JSON."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from casroa.atomic import UNREADABLE, write_atomic, write_text_atomic
from casroa.errors import ModelError
from casroa.jsonable import dumps, loads
from casroa.nn.mlp import MLP, Layer

__all__ = ["load_mlp", "network_files", "save_mlp"]

FORMAT = "casroa-mlp-1"


def network_files(stem) -> tuple[Path, Path]:
    """The ``.json`` and ``.npz`` of a saved network named by its stem, or by either file: only those
    two suffixes are taken off (``net.v2`` is the stem of ``net.v2.json``, not of ``net.json``)."""
    stem = Path(stem)
    if stem.suffix in (".json", ".npz"):
        stem = stem.with_suffix("")
    return stem.with_name(stem.name + ".json"), stem.with_name(stem.name + ".npz")


def save_mlp(mlp: MLP, stem) -> tuple[Path, Path]:
    """Write ``stem.npz`` (arrays) and ``stem.json`` (architecture, names, metadata)."""
    json_path, npz_path = network_files(stem)
    arrays = {"in_mean": mlp.in_mean, "in_std": mlp.in_std, "out_mean": mlp.out_mean, "out_std": mlp.out_std}
    for i, layer in enumerate(mlp.layers):
        if layer.kind == "linear":
            arrays[f"layer{i}_weight"] = np.asarray(layer.weight, float)
            arrays[f"layer{i}_bias"] = np.asarray(layer.bias, float)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    npz = write_atomic(npz_path, lambda tmp: Path(tmp).write_bytes(buf.getvalue()))
    meta = {"format": FORMAT, "architecture": mlp.architecture(), "input_names": list(mlp.input_names),
            "output_names": list(mlp.output_names), "meta": mlp.meta}
    js = write_text_atomic(json_path, dumps(meta, indent=2) + "\n")
    return npz, js


def load_mlp(stem) -> MLP:
    """Read a network saved by :func:`save_mlp`, checking shapes and finiteness."""
    js, npz = network_files(stem)
    try:
        meta = loads(js.read_text())
        data = np.load(npz, allow_pickle=False)
    except UNREADABLE as exc:
        raise ModelError(f"cannot read network '{stem}': {exc}") from None
    if meta.get("format") != FORMAT:
        raise ModelError(f"{js}: expected format '{FORMAT}', got {meta.get('format')!r}")
    layers = []
    for i, entry in enumerate(meta["architecture"]):
        kind = entry[0]
        if kind == "linear":
            try:
                W, b = data[f"layer{i}_weight"], data[f"layer{i}_bias"]
            except KeyError:
                raise ModelError(f"{npz}: missing weights of layer {i}") from None
            if W.shape != (entry[2], entry[1]):
                raise ModelError(f"{npz}: layer {i} weight has shape {W.shape}, the architecture says "
                                 f"({entry[2]}, {entry[1]})")
            layers.append(Layer(kind="linear", weight=W, bias=b))
        elif kind == "softplus":
            layers.append(Layer(kind="softplus", beta=float(entry[1]), threshold=float(entry[2])))
        else:
            layers.append(Layer(kind=kind))
    try:
        return MLP(layers=tuple(layers), in_mean=data["in_mean"], in_std=data["in_std"], out_mean=data["out_mean"],
                   out_std=data["out_std"], input_names=tuple(meta.get("input_names", ())),
                   output_names=tuple(meta.get("output_names", ())), meta=meta.get("meta", {}))
    except ModelError as exc:
        raise ModelError(f"{npz}: {exc}") from None
