"""`graph_costs_of`: each graph's FLOPs and bytes at the radar slots its measured frames ran at."""

from __future__ import annotations

from sparc.benchmarks.rows import graph_costs_of, radar_slots


def _cost(flops: int) -> dict:
    return {"flops": flops, "bytes_moved": 10 * flops, "bytes_min": flops // 2}


COSTS = {  # {precision: {radar slots: {graph: cost}}}: the camera's cost does not depend on the slots
    "fp32": {
        2048: {"camera_backbone": _cost(900), "radar_encoder": _cost(40), "fusion_decoder": _cost(400)},
        1024: {"camera_backbone": _cost(900), "radar_encoder": _cost(20), "fusion_decoder": _cost(300)},
    },
    "int8": {2048: {"camera_backbone": _cost(800), "radar_encoder": _cost(30), "fusion_decoder": _cost(380)}},
}
RAN = {"camera_backbone": "ort/fp32", "radar_encoder": "ort/fp32", "fusion_decoder": "ort/fp32"}


def test_frames_in_a_bucket_count_the_buckets_graphs():
    out = graph_costs_of(RAN, COSTS, {1024: 5})
    assert out["fusion_decoder"]["flops"] == 300 and out["radar_encoder"]["flops"] == 20
    assert out["camera_backbone"]["flops"] == 900


def test_frames_at_two_slot_counts_average_their_graphs_costs_by_frames():
    out = graph_costs_of(RAN, COSTS, {1024: 3, 2048: 1})
    assert out["fusion_decoder"] == {"flops": 325, "bytes_moved": 3250, "bytes_min": 162}


def test_frames_without_recorded_slots_count_the_full_size_graphs():
    assert graph_costs_of(RAN, COSTS, {})["fusion_decoder"]["flops"] == 400


def test_torch_and_openvino_bf16_count_the_fp32_graphs():
    ran = {"fusion_decoder": "openvino/bf16", "camera_backbone": "torch/compile"}
    out = graph_costs_of(ran, COSTS, {1024: 2})
    assert out["fusion_decoder"]["flops"] == 300 and out["camera_backbone"]["flops"] == 900


def test_radar_slots_counts_measured_frames_per_slot_count_over_repeats():
    repeats = [{"radar_slots": [1024, 2048, 1024]}, {"radar_slots": [1024]}, {}]
    assert radar_slots(repeats) == {1024: 3, 2048: 1}
