"""A small helper for writing ONNX graphs by hand with ``onnx.helper``.

Keeps node and initializer names unique and readable, so a converted graph can
be debugged by name against the source weights.
"""

from __future__ import annotations

import numpy as np
import onnx
import onnx.shape_inference
import onnx.utils
from onnx import TensorProto, helper, numpy_helper

# Opset 17 needs IR >= 8; ONNX Runtime 1.31 reads both (the MiniLM source graph is IR 10 / opset 17).
IR_VERSION = 8
OPSET = 17

DTYPE_TO_ONNX = {
    "float32": TensorProto.FLOAT,
    "float16": TensorProto.FLOAT16,
    "int64": TensorProto.INT64,
    "int32": TensorProto.INT32,
    "uint8": TensorProto.UINT8,
    "bool": TensorProto.BOOL,
}
ONNX_TO_DTYPE = {v: k for k, v in DTYPE_TO_ONNX.items()}


class GraphBuilder:
    def __init__(self, name: str):
        self.name = name
        self.nodes: list[onnx.NodeProto] = []
        self.initializers: list[onnx.TensorProto] = []
        self.inputs: list[onnx.ValueInfoProto] = []
        self.outputs: list[onnx.ValueInfoProto] = []
        self._used: set[str] = set()
        self._constants: dict[tuple, str] = {}

    def unique(self, base: str) -> str:
        name = base
        counter = 1
        while name in self._used:
            name = f"{base}_{counter}"
            counter += 1
        self._used.add(name)
        return name

    def input(self, name: str, dtype: str, shape: list) -> str:
        self._used.add(name)
        self.inputs.append(helper.make_tensor_value_info(name, DTYPE_TO_ONNX[dtype], shape))
        return name

    def output(self, value: str, name: str, dtype: str, shape: list) -> str:
        if value != name:
            self.op("Identity", [value], name=name, out=name)
        self.outputs.append(helper.make_tensor_value_info(name, DTYPE_TO_ONNX[dtype], shape))
        return name

    def weight(self, name: str, array: np.ndarray) -> str:
        name = self.unique(name)
        self.initializers.append(numpy_helper.from_array(np.ascontiguousarray(array), name))
        return name

    def const(self, value, dtype=np.int64) -> str:
        """A small shared constant initializer (shapes, axes, scalars)."""
        array = np.asarray(value, dtype=dtype)
        key = (array.dtype.str, array.shape, array.tobytes())
        if key not in self._constants:
            self._constants[key] = self.weight("const", array)
        return self._constants[key]

    def op(self, op_type: str, inputs: list[str], name: str | None = None, out: str | list[str] | None = None,
           outputs: int = 1, domain: str = "", **attrs):
        node_name = self.unique(name or op_type)
        if outputs == 1:
            out_names = [out if out is not None else self.unique(node_name + "_out")]
            if out is not None:
                self._used.add(out)
        elif out is not None:
            if len(out) != outputs:
                raise ValueError(f"{node_name}: {len(out)} output names for {outputs} outputs")
            out_names = list(out)
            self._used.update(out_names)
        else:
            out_names = [self.unique(f"{node_name}_out{i}") for i in range(outputs)]
        self.nodes.append(helper.make_node(op_type, inputs, out_names, name=node_name, domain=domain, **attrs))
        return out_names[0] if outputs == 1 else out_names

    def model(self, extra_opsets: dict[str, int] | None = None, doc: str = "") -> onnx.ModelProto:
        graph = helper.make_graph(self.nodes, self.name, self.inputs, self.outputs, self.initializers)
        opsets = [helper.make_opsetid("", OPSET)]
        for domain, version in (extra_opsets or {}).items():
            opsets.append(helper.make_opsetid(domain, version))
        model = helper.make_model(graph, opset_imports=opsets, producer_name="aeronav-builder", doc_string=doc)
        model.ir_version = IR_VERSION
        return model


def value_info_spec(value: onnx.ValueInfoProto) -> dict:
    """Name, dtype string and shape (ints or symbols) of a graph input/output."""
    tensor = value.type.tensor_type
    dims = []
    for dim in tensor.shape.dim:
        if dim.HasField("dim_value"):
            dims.append(int(dim.dim_value))
        elif dim.HasField("dim_param"):
            dims.append(dim.dim_param)
        else:
            dims.append("?")
    return {"name": value.name, "dtype": ONNX_TO_DTYPE[tensor.elem_type], "shape": dims}


# The tensor between the two parts of a split vision graph (the roles `vision_stem` and
# `vision_trunk`, models/README.md).
STEM = "stem"


def split_graph(model: onnx.ModelProto, at: str, first_input: str = "pixel_values",
                last_output: str = "tokens") -> tuple[onnx.ModelProto, onnx.ModelProto]:
    """``model`` as two graphs: ``first_input`` -> ``stem`` (the tensor ``at``, renamed) and
    ``stem`` -> ``last_output``. Every node is in exactly one of them, unchanged."""
    consumers = [n.name for n in model.graph.node if at in n.input]
    if len(consumers) != 1:
        raise ValueError(f"cut tensor {at!r} has consumers {consumers}: expected exactly one, "
                         "so that no later node reads the stem's other tensors")
    extractor = onnx.utils.Extractor(onnx.shape_inference.infer_shapes(model))
    stem = extractor.extract_model([first_input], [at])
    trunk = extractor.extract_model([at], [last_output])
    if len(stem.graph.node) + len(trunk.graph.node) != len(model.graph.node):
        raise ValueError(f"cutting at {at!r} does not split the graph's {len(model.graph.node)} nodes in two")
    for part, layers in ((stem, f"up to {at}"), (trunk, f"after {at}")):
        for node in part.graph.node:
            node.input[:] = [STEM if i == at else i for i in node.input]
            node.output[:] = [STEM if o == at else o for o in node.output]
        for value in list(part.graph.input) + list(part.graph.output):
            if value.name == at:
                value.name = STEM
                value.type.tensor_type.shape.dim[0].dim_param = "batch"
        # The extractor keeps the inferred shape of every inner tensor; the graphs need none.
        del part.graph.value_info[:]
        del part.opset_import[:]
        part.opset_import.extend(model.opset_import)
        part.ir_version, part.producer_name = model.ir_version, model.producer_name
        part.doc_string = f"{model.doc_string}: its layers {layers}"
        onnx.checker.check_model(part)
    return stem, trunk
