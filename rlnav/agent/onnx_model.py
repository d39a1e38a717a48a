"""A DQN model as an ONNX file, for consumers that run ONNX (C++, embedded) and for the planner itself.

The graph is written from the model's numpy weights with ``onnx.helper`` (no torch): one input
``state``, float32 ``[batch, dim]``, the encoded state already multiplied by the encoder's
``input_scale`` (what the network sees: the Gymnasium env's observation before its clipping); one
output ``q``, float32 ``[batch, actions]``. The batch dimension is dynamic.

Everything else a planner needs travels in the ONNX model's ``metadata_props``, one JSON value per
field of the ``.rlnav`` body (``agent``, ``encoding``, ``state_names``, ``actions``, ``profile``,
``reward``, ``dt``, ``network`` with ``input_scale``, ``training``, ``seed``, ``code_version``,
``created``, ``metrics``), under ``rlnav.<field>``, plus ``rlnav.format`` = ``rlnav-onnx`` and
``rlnav.format_version``. So ``ModelFile.load("F.onnx")`` gives the same model back (its weights read
from the graph's initializers, checked as a ``.rlnav`` file's are), and the planner runs the graph
with onnxruntime.

``rlnav export --onnx --model M --out F.onnx`` writes one (without ``--model``: the shipped default).
"""

from __future__ import annotations

import json

import numpy as np

from rlnav.agent.model import ModelError, ModelFile, _plain

FORMAT = "rlnav-onnx"
FORMAT_VERSION = 1
PREFIX = "rlnav."
OPSET = 17              # what most deployed runtimes read
IR_VERSION = 8
INPUT, OUTPUT = "state", "q"


def looks_like_onnx(data: bytes) -> bool:
    """An ONNX ModelProto starts with its ir_version (field 1, varint); an rlnav envelope is a msgpack map."""
    return data[:1] == b"\x08"


def to_onnx(model: ModelFile) -> bytes:
    """The serialised ONNX model of a DQN ``model``; ModelError for a Q-table."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    model.validate()
    if model.agent != "dqn":
        raise ModelError(f"an ONNX export needs a dqn model; this is a {model.agent} model (a Q-table, "
                         f"not a network)")
    spec, p = model.network, model.params
    dim, n_act = model.encoding.dim, len(model.actions)
    inits = [numpy_helper.from_array(np.ascontiguousarray(v, np.float32), k) for k, v in p.items()]
    nodes, h = [], INPUT
    for i in range(len(spec.hidden)):
        nodes += [helper.make_node("Gemm", [h, f"fc{i}.weight", f"fc{i}.bias"], [f"fc{i}"], transB=1),
                  helper.make_node("Relu", [f"fc{i}"], [f"h{i}"])]
        h = f"h{i}"
    if spec.dueling:
        nodes += [helper.make_node("Gemm", [h, "value.weight", "value.bias"], ["value"], transB=1),
                  helper.make_node("Gemm", [h, "advantage.weight", "advantage.bias"], ["advantage"], transB=1),
                  helper.make_node("ReduceMean", ["advantage"], ["advantage_mean"], axes=[1], keepdims=1),
                  helper.make_node("Sub", ["advantage", "advantage_mean"], ["advantage_centred"]),
                  helper.make_node("Add", ["value", "advantage_centred"], [OUTPUT])]
    else:
        nodes.append(helper.make_node("Gemm", [h, "out.weight", "out.bias"], [OUTPUT], transB=1))
    graph = helper.make_graph(
        nodes, f"rlnav_{model.agent}", [helper.make_tensor_value_info(INPUT, TensorProto.FLOAT, ["batch", dim])],
        [helper.make_tensor_value_info(OUTPUT, TensorProto.FLOAT, ["batch", n_act])], initializer=inits)
    om = helper.make_model(graph, producer_name="rlnav", producer_version=model.code_version or "",
                           opset_imports=[helper.make_opsetid("", OPSET)], ir_version=IR_VERSION,
                           doc_string=f"Q-values of the {n_act} actions of an rlnav DQN; input: the encoded "
                                      f"state times rlnav.network.input_scale")
    body = model.body()
    fields = {k: v for k, v in body.items() if k != "params"}
    meta = {"format": FORMAT, "format_version": FORMAT_VERSION, **fields}
    helper.set_model_props(om, {PREFIX + k: json.dumps(_plain(v)) for k, v in meta.items()})
    onnx.checker.check_model(om, full_check=True)
    return om.SerializeToString()


def from_onnx(data: bytes) -> ModelFile:
    """The model of an rlnav ONNX file (its graph kept to run), checked as a ``.rlnav`` file is;
    ModelError for anything else."""
    import onnx
    from onnx import numpy_helper

    try:
        om = onnx.load_from_string(bytes(data))
    except Exception as e:          # protobuf's DecodeError and friends
        raise ModelError(f"not a model file (neither an rlnav model nor ONNX: {type(e).__name__})") from None
    props = {p.key[len(PREFIX):]: p.value for p in om.metadata_props if p.key.startswith(PREFIX)}
    if props.get("format") != json.dumps(FORMAT):
        raise ModelError(f"an ONNX model without rlnav's metadata (no {PREFIX}format = {FORMAT!r}); the planner "
                         f"needs the encoding, actions and profile it carries: export it with rlnav export --onnx")
    version = json.loads(props["format_version"])
    if version != FORMAT_VERSION:
        raise ModelError(f"rlnav ONNX format version {version!r}; this code reads {FORMAT_VERSION}")
    body = {k: json.loads(v) for k, v in props.items() if k not in ("format", "format_version")}
    body["params"] = {}
    for t in om.graph.initializer:
        a = numpy_helper.to_array(t)
        body["params"][t.name] = {"shape": list(a.shape), "data": np.ascontiguousarray(a, "<f4").tobytes()}
    m = ModelFile.from_body(body)
    if m.agent != "dqn":
        raise ModelError(f"an rlnav ONNX model of agent {m.agent!r}; only dqn models are exported")
    ins, outs = om.graph.input, om.graph.output
    dims = [[d.dim_value or d.dim_param for d in v.type.tensor_type.shape.dim] for v in (*ins, *outs)]
    if [v.name for v in ins] != [INPUT] or [v.name for v in outs] != [OUTPUT] or \
            [d[1:] for d in dims] != [[m.encoding.dim], [len(m.actions)]]:
        raise ModelError(f"the ONNX graph's input/output {dims} do not fit the encoding ({m.encoding.dim} values) "
                         f"and the {len(m.actions)} actions")
    m.onnx = bytes(data)
    return m


class OnnxQNet:
    """:class:`~rlnav.agent.model.NumpyQNet`'s interface over onnxruntime: encoded state(s) in,
    Q-values out."""

    def __init__(self, data: bytes, scale: np.ndarray):
        import onnxruntime as ort
        opts = ort.SessionOptions()
        # one decision per control period: a thread pool only adds wake-up latency
        opts.intra_op_num_threads = opts.inter_op_num_threads = 1
        self.session = ort.InferenceSession(data, opts, providers=["CPUExecutionProvider"])
        self.scale = np.asarray(scale, dtype=np.float32)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32) * self.scale
        q = self.session.run([OUTPUT], {INPUT: np.atleast_2d(x)})[0]
        return q[0] if x.ndim == 1 else q
