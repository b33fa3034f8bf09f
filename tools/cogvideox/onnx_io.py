"""ONNX export, post-passes, checks and onnxruntime sessions.

Every graph goes through ``export_graph``:

1. ``torch.onnx.export(..., dynamo=True, opset_version=18)``. Opset 18 because the dynamo
   exporter only implements 18 and down-converting the transformer to 17 leaves an invalid
   ``Split(num_outputs=...)``.
2. ``constant_initializers_to_constant_of_shape``: the exporter's optimiser folds activation-sized
   zero tensors (the VJP's slice/pad backward buffers) into initializers. Each initializer whose
   elements are all equal becomes a ``ConstantOfShape`` node again; values are unchanged, only the
   file shrinks (tiny VJP 4.7 MB -> 0.4 MB; at 480x720 the folded buffers would be gigabytes).
3. Saved with the weights inline, or as external data (``<file>.data``) when they pass
   ``EXTERNAL_DATA_THRESHOLD`` (protobuf cannot serialise 2 GB), then stripped of doc strings,
   ``metadata_props`` (the exporter's stack traces, about half the raw file) and ``value_info``.
4. ``onnx.checker.check_model(path, full_check=True)``.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np
import onnx
import onnx_ir as ir
import onnxruntime as ort
import torch

OPSET = 18
# Models whose initializers pass this many bytes keep their weights in "<file>.data".
EXTERNAL_DATA_THRESHOLD = 1_800_000_000
# Initializers with at least this many equal elements become ConstantOfShape.
CONSTANT_OF_SHAPE_MIN_ELEMENTS = 64


def constant_initializers_to_constant_of_shape(model: ir.Model,
                                               min_elements: int = CONSTANT_OF_SHAPE_MIN_ELEMENTS) -> int:
    """Replace every initializer whose elements are all equal by a ConstantOfShape node.

    Returns the number of initializers replaced. Semantics-preserving for any initializer.
    """
    graph = model.graph
    replaced = 0
    first = next(iter(graph), None)
    for name in sorted(graph.initializers):
        value = graph.initializers[name]
        if value in graph.inputs or value in graph.outputs or value.const_value is None:
            continue
        tensor = value.const_value
        if tensor.size < min_elements:
            continue
        arr = tensor.numpy()
        flat = arr.reshape(-1)
        if not (flat == flat[0]).all():
            continue
        shape_node = ir.node("Constant", [], {"value": ir.tensor(np.array(arr.shape, dtype=np.int64))},
                             name=f"{name}_shape")
        fill = ir.node("ConstantOfShape", [shape_node.outputs[0]],
                       {"value": ir.tensor(np.array([flat[0]], dtype=arr.dtype))}, name=f"{name}_fill")
        if first is None:
            graph.extend([shape_node, fill])
        else:
            graph.insert_before(first, [shape_node, fill])
        fill.outputs[0].name = f"{name}_filled"
        fill.outputs[0].type = value.type
        fill.outputs[0].shape = value.shape
        ir.convenience.replace_all_uses_with(value, fill.outputs[0])
        graph.initializers.pop(name)
        replaced += 1
    return replaced


def strip_proto(proto: onnx.ModelProto) -> None:
    """Drop doc strings, metadata_props and value_info (no effect on what the graph computes)."""
    proto.doc_string = ""
    del proto.metadata_props[:]
    graph = proto.graph
    graph.doc_string = ""
    del graph.value_info[:]
    if hasattr(graph, "metadata_props"):
        del graph.metadata_props[:]
    for node in graph.node:
        node.doc_string = ""
        if hasattr(node, "metadata_props"):
            del node.metadata_props[:]
    for seq in (graph.input, graph.output):
        for v in seq:
            v.doc_string = ""
            if hasattr(v, "metadata_props"):
                del v.metadata_props[:]
    for init in graph.initializer:
        init.doc_string = ""
        if hasattr(init, "metadata_props"):
            del init.metadata_props[:]


def _initializer_bytes(model: ir.Model) -> int:
    return sum(v.const_value.nbytes for v in model.graph.initializers.values() if v.const_value is not None)


def export_graph(module: torch.nn.Module, args: tuple, path: Path, input_names: list[str],
                 output_names: list[str], dynamic_shapes=None, log=print) -> dict:
    """Export ``module`` at ``args`` to ``path`` (see the module docstring). Returns facts for the log."""
    program = torch.onnx.export(module, args, dynamo=True, opset_version=OPSET, input_names=input_names,
                                output_names=output_names, dynamic_shapes=dynamic_shapes, external_data=False,
                                optimize=True, verbose=False)
    model = program.model
    got_in = [v.name for v in model.graph.inputs]
    got_out = [v.name for v in model.graph.outputs]
    if got_in != input_names or got_out != output_names:
        raise RuntimeError(f"{path.name}: exported names {got_in} -> {got_out}, wanted {input_names} -> "
                           f"{output_names}")
    replaced = constant_initializers_to_constant_of_shape(model)
    external = _initializer_bytes(model) > EXTERNAL_DATA_THRESHOLD
    data_name = path.name + ".data"
    if external:
        ir.save(model, path, external_data=data_name)
        proto = onnx.load(str(path), load_external_data=False)
    else:
        proto = ir.serde.serialize_model(model)
    del program, model
    strip_proto(proto)
    onnx.save_model(proto, str(path))
    del proto
    onnx.checker.check_model(str(path), full_check=True)
    files = [path.name] + ([data_name] if external else [])
    info = {"files": files, "constant_of_shape_rewrites": replaced,
            "bytes": sum(os.path.getsize(path.parent / f) for f in files)}
    log(f"  {path.name}: {info['bytes']:,} bytes{' (external data)' if external else ''}, "
        f"{replaced} constant initializers -> ConstantOfShape, check_model(full_check) ok")
    return info


# onnxruntime intra-op threads for the verification sessions (0 = onnxruntime's default).
ORT_THREADS = 0


def session(path: Path) -> ort.InferenceSession:
    """A CPU session with default graph optimisations, as the Rust side creates by default."""
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = ORT_THREADS
    return ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])


def run(sess: ort.InferenceSession, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    names = [o.name for o in sess.get_outputs()]
    return dict(zip(names, sess.run(names, feeds)))


def graph_io(path: Path) -> tuple[list[dict], list[dict]]:
    """Names, shapes (-1 for symbolic dims) and dtypes as recorded in the ONNX file."""
    proto = onnx.load(str(path), load_external_data=False)

    def describe(v):
        t = v.type.tensor_type
        shape = [d.dim_value if d.HasField("dim_value") else -1 for d in t.shape.dim]
        dtype = onnx.helper.tensor_dtype_to_np_dtype(t.elem_type).name
        return {"name": v.name, "shape": shape, "dtype": dtype}

    return [describe(v) for v in proto.graph.input], [describe(v) for v in proto.graph.output]


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def save_npy(path: Path, array: np.ndarray, dtype=np.float32) -> None:
    """numpy format 1.0, little-endian, C order."""
    arr = np.ascontiguousarray(np.asarray(array, dtype=np.dtype(dtype).newbyteorder("<")))
    with open(path, "wb") as f:
        np.lib.format.write_array(f, arr, version=(1, 0), allow_pickle=False)
