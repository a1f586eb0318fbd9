"""Helpers of the native kernels' tests: a one-node model run through its ONNX body, and the inputs a
stored frame gives every node of one op in an exported graph."""


def run_body(model, feeds):
    """A one-node model's output on ONNX Runtime, i.e. through the op's ONNX function body."""
    return run_body_outputs(model, feeds)[0]


def run_body_outputs(model, feeds):
    """Every output of a one-node model on ONNX Runtime (the op's ONNX function body), in order."""
    import onnxruntime

    session = onnxruntime.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    return session.run(None, feeds)


def native_outputs(native_library, model, op_type: str):
    """`feeds -> [outputs]` of a one-node model compiled by OpenVINO with the extension library, whose
    node must be the library's `op_type` operation (2 threads)."""
    import numpy as np
    import openvino

    core = openvino.Core()
    core.add_extension(str(native_library))
    ov_model = core.read_model(model.SerializeToString())
    assert op_type in {op.get_type_name() for op in ov_model.get_ops()}
    compiled = core.compile_model(ov_model, "CPU", {"INFERENCE_NUM_THREADS": 2})
    return lambda feeds: [np.asarray(v) for v in compiled(feeds).values()]


def node_inputs(model, check_path, op_type: str, types: tuple[int, ...]):
    """[(attributes, feeds)] of every `op_type` node of `model` (an onnx.ModelProto) on the stored check
    frame, computed by ONNX Runtime; `types`: the element types of the node's inputs, in order."""
    import numpy as np
    import onnxruntime
    from onnx import TensorProto, helper

    nodes = [n for n in model.graph.node if n.op_type == op_type]
    have = {o.name for o in model.graph.output}
    for n in nodes:
        model.graph.output.extend(
            helper.make_tensor_value_info(i, t, None) for i, t in zip(n.input, types) if i not in have
        )
        have |= set(n.input)
    frame = np.load(check_path)
    feeds = {k[3:]: frame[k] for k in frame.files if k.startswith("in.")}
    session = onnxruntime.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    values = dict(zip([o.name for o in session.get_outputs()], session.run(None, feeds)))
    # ORT's int64 arrays are numpy longlong, which OpenVINO's feeds do not take: np.int64 (long)
    ints = {i for n in nodes for i, t in zip(n.input, types) if t == TensorProto.INT64}
    fix = {k: v.astype(np.int64) if k in ints else v for k, v in values.items()}
    return [({a.name: a.i for a in n.attribute}, [fix[i] for i in n.input]) for n in nodes]
