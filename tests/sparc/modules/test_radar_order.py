"""The numpy radar indices (sparc.runtime.preprocess.radar_order) equal the torch reference exactly,
and the radar encoder computes the same features from fed indices as from points alone."""

import numpy as np
import pytest
import torch

from sparc.config import PRESETS, SERIAL_ORDERS, get_config, reduced_config
from sparc.modules import serialization as ref
from sparc.modules.radar_encoder import RadarEncoder
from sparc.runtime.preprocess import radar_order
from sparc.spec import radar_encoder_spec

torch.set_num_threads(2)


def cloud(cfg, n_valid: int, seed: int, cluster: bool = True):
    """Points over the whole range (and outside it), near-duplicates sharing cells (`cluster`), junk in
    padding."""
    rng = np.random.default_rng(seed)
    p = cfg.max_radar_points
    lo, hi = np.array(cfg.point_cloud_range[:3]), np.array(cfg.point_cloud_range[3:])
    pts = rng.normal(size=(p, 7)).astype(np.float32)
    pts[:, :3] = rng.uniform(lo - 2, hi + 2, (p, 3))
    if cluster:  # shared cells at every level
        pts[: p // 8, :3] = pts[0, :3] + rng.uniform(0, 0.2, (p // 8, 3))
    pts[p // 8 : p // 8 + 4, :3] = [lo, hi - 1e-4, [lo[0], hi[1] - 1e-4, lo[2]], hi + 5]  # range corners
    valid = rng.permutation(np.arange(p) < n_valid)
    pts[~valid] = rng.normal(size=((~valid).sum(), 7)) * 100  # padding junk: must not matter
    return pts, valid


def torch_reference(cfg, pts, valid):
    """The pre-change in-graph computation (torch int64): perms/inverses per level and order, pooling."""
    r = cfg.radar
    depth = ref.bit_depth(cfg)
    v = torch.from_numpy(valid)
    xyz = torch.where(v[:, None], torch.from_numpy(pts[:, :3]), 0.0)
    pcr_min = torch.tensor(cfg.point_cloud_range[:3], dtype=torch.float32)
    grid = ref.grid_coords(xyz, pcr_min, float(r.grid_size), ref.grid_cells(cfg))
    orders = ("z",) if r.mode == "neighbour" else r.orders
    levels = 1 if r.mode == "neighbour" else r.num_stages
    perms, invs, pools = [], [], []
    for level in range(levels):
        got = [ref.serialize(grid, v, depth, o) for o in orders]
        perms.append(torch.stack([a for a, _ in got]))
        invs.append(torch.stack([b for _, b in got]))
        if level + 1 < levels:
            grid, rep, v = ref.pool_cells(grid, v, depth)
            pools.append(rep)
            depth = max(depth - 1, 1)
    out = {"radar_perm": torch.stack(perms), "radar_inverse": torch.stack(invs)}
    if pools:
        out["radar_pool"] = torch.stack(pools)
    return {k: t.numpy() for k, t in out.items()}


@pytest.mark.parametrize("name", sorted(PRESETS))
@pytest.mark.parametrize("n_valid", [0, 1, 300, 512])
def test_numpy_indices_equal_the_torch_reference(name, n_valid):
    cfg = reduced_config(name, max_radar_points=512)
    pts, valid = cloud(cfg, n_valid, seed=n_valid)
    got = radar_order.radar_indices(cfg, pts, valid)
    want = torch_reference(cfg, pts, valid)
    specs = [t for t in radar_encoder_spec(cfg).inputs if t.dtype == "int32"]
    assert sorted(got) == sorted(t.name for t in specs)
    for t in specs:
        assert got[t.name].dtype == np.int32 and got[t.name].shape == t.shape
        np.testing.assert_array_equal(got[t.name], want[t.name].reshape(t.shape), err_msg=t.name)


@pytest.mark.parametrize("depth", [1, 4, 11, 16])
@pytest.mark.parametrize("order", SERIAL_ORDERS)
def test_codes_equal_the_torch_reference_at_every_depth(depth, order):
    rng = np.random.default_rng(depth)
    grid = rng.integers(0, 1 << depth, (4000, 3))
    np.testing.assert_array_equal(
        radar_order.encode(grid, depth, order), ref.encode(torch.from_numpy(grid), depth, order).numpy()
    )


def test_depths_used_by_the_presets_fit_int64_keys_and_int32_indices():
    for name in PRESETS:
        cfg = get_config(name)
        depth = radar_order.bit_depth(cfg.point_cloud_range, cfg.radar.grid_size)
        assert depth == ref.bit_depth(cfg) and 3 * depth > 31  # the codes need more than 32 bits
        assert 3 * depth + cfg.max_radar_points.bit_length() <= 62


@pytest.mark.parametrize("name", ["tiny", "base"])
def test_encoder_features_are_the_same_from_fed_indices(name):
    cfg = reduced_config(name, max_radar_points=256)
    torch.manual_seed(0)
    model = RadarEncoder(cfg).eval()
    pts, valid = cloud(cfg, 150, seed=3)
    pts[~valid] = 0
    idx = radar_order.radar_indices(cfg, pts, valid)
    spec = radar_encoder_spec(cfg)
    feeds = {"radar_points": pts, "radar_valid": valid, **idx}
    with torch.no_grad():
        a = model(*(torch.from_numpy(feeds[n]) for n in spec.input_names))
        b = model(torch.from_numpy(pts), torch.from_numpy(valid))
    assert torch.equal(a, b)


INT_ARITHMETIC = {"Add", "Sub", "Mul", "Div", "Mod", "Neg", "ReduceSum", "CumSum", "MatMul", "Pow"}
BITWISE = {"BitwiseAnd", "BitwiseOr", "BitwiseXor", "BitwiseNot", "BitShift"}


@pytest.mark.parametrize("name", ["tiny", "base"])
def test_exported_radar_encoder_has_no_wide_integer_arithmetic(name):
    """The graph does no bit work and no int64 arithmetic, and every int64 value it computes (an index
    or its Cast) stays below 2^31: all computed int64 intermediates are made outputs and evaluated on a
    cloud spread over the whole range (constants such as Slice's INT64_MAX end are not computed)."""
    onnx = pytest.importorskip("onnx")
    ort = pytest.importorskip("onnxruntime")
    from sparc.export.graphs import export_graph

    cfg = reduced_config(name, max_radar_points=256)
    torch.manual_seed(0)
    model = RadarEncoder(cfg).eval()
    spec = radar_encoder_spec(cfg)
    proto = export_graph(model, spec, ops_mode="standard")
    g = proto.graph
    assert not {n.op_type for n in g.node} & BITWISE
    inferred = onnx.shape_inference.infer_shapes(proto)
    int64 = {
        v.name for v in inferred.graph.value_info if v.type.tensor_type.elem_type == onnx.TensorProto.INT64
    }
    assert not [t for t in g.input if t.type.tensor_type.elem_type == onnx.TensorProto.INT64]
    arithmetic = [n.name for n in g.node if n.op_type in INT_ARITHMETIC and any(o in int64 for o in n.output)]
    assert not arithmetic
    constants = {i.name for i in g.initializer} | {
        o for n in g.node if n.op_type == "Constant" for o in n.output
    }
    int64 -= constants
    g.output.extend(
        onnx.helper.make_tensor_value_info(v, onnx.TensorProto.INT64, None) for v in sorted(int64)
    )
    pts, valid = cloud(cfg, 200, seed=5, cluster=False)  # no near-ties in the kNN (torch vs ORT order)
    pts[~valid] = 0
    feeds = {"radar_points": pts, "radar_valid": valid, **radar_order.radar_indices(cfg, pts, valid)}
    sess = ort.InferenceSession(proto.SerializeToString(), providers=["CPUExecutionProvider"])
    outs = dict(zip([o.name for o in sess.get_outputs()], sess.run(None, feeds)))
    widest = max((int(np.abs(outs[v]).max(initial=0)) for v in int64), default=0)
    assert widest < 2**31, widest
    with torch.no_grad():
        want = model(*(torch.from_numpy(feeds[n]) for n in spec.input_names)).numpy()
    np.testing.assert_allclose(outs["radar_feats"], want, atol=1e-4, rtol=1e-4)
