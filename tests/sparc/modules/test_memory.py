"""Temporal memory: propagation by ego motion, scene-start reset and push."""

import math

import torch

from sparc.modules.memory import MemoryState, memory_valid, propagate, push

torch.set_num_threads(2)


def _state(m: int = 5, c: int = 4, seed: int = 0) -> MemoryState:
    g = torch.Generator().manual_seed(seed)
    pose = torch.eye(4).repeat(m, 1, 1)
    pose[:, :3, 3] = torch.randn(m, 3, generator=g)
    return MemoryState(
        torch.randn(m, c, generator=g),
        torch.randn(m, 3, generator=g) * 10,
        torch.randn(m, 2, generator=g),
        torch.rand(m, 1, generator=g),
        pose,
    )


def _ego_delta(yaw_deg: float, t) -> torch.Tensor:
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    d = torch.eye(4)
    d[:2, :2] = torch.tensor([[c, -s], [s, c]])
    d[:3, 3] = torch.tensor(t)
    return d


def test_propagated_entry_moves_exactly_by_the_ego_motion():
    state = _state()
    state.ref[0] = torch.tensor([10.0, 0.0, 1.0])
    state.vel[0] = torch.tensor([2.0, 0.0])
    delta = _ego_delta(30.0, [2.0, -1.0, 0.5])
    out = propagate(state, delta, torch.tensor([0.5]), torch.tensor([1.0]))
    c, s = math.cos(math.radians(30.0)), math.sin(math.radians(30.0))
    torch.testing.assert_close(out.ref[0], torch.tensor([10 * c + 2.0, 10 * s - 1.0, 1.5]))
    torch.testing.assert_close(out.vel[0], torch.tensor([2 * c, 2 * s]))
    torch.testing.assert_close(out.pose, delta @ state.pose)
    torch.testing.assert_close(out.age, state.age + 0.5)
    torch.testing.assert_close(out.embed, state.embed)


def test_scene_start_zeroes_every_memory_tensor_and_invalidates_entries():
    out = propagate(_state(), _ego_delta(10.0, [1.0, 2.0, 0.0]), torch.tensor([0.5]), torch.tensor([0.0]))
    assert all((t == 0).all() for t in out)
    assert not memory_valid(out).any()


def test_push_prepends_the_top_scoring_queries_with_age_zero_and_identity_pose():
    state = _state(m=5)
    q = 4
    embed, centre, vel = torch.randn(q, 4), torch.randn(q, 3), torch.randn(q, 2)
    score = torch.tensor([0.1, 0.9, 0.5, 0.7])
    out = push(state, embed, centre, vel, score, torch.ones(q, dtype=torch.bool), k=2)
    assert torch.equal(out.embed[:2], embed[[1, 3]]) and torch.equal(out.ref[:2], centre[[1, 3]])
    assert torch.equal(out.vel[:2], vel[[1, 3]]) and (out.age[:2] == 0).all()
    assert torch.equal(out.pose[:2], torch.eye(4).expand(2, 4, 4))
    assert torch.equal(out.embed[2:], state.embed[:3])  # the queue, truncated to its length
    assert memory_valid(out).all()


def test_push_stores_a_picked_invalid_query_as_an_invalid_entry():
    state = _state(m=5)
    valid = torch.tensor([True, False, False])
    out = push(
        state,
        torch.randn(3, 4),
        torch.randn(3, 3),
        torch.randn(3, 2),
        torch.tensor([0.5, 0.0, 0.0]),
        valid,
        k=2,
    )
    assert memory_valid(out)[:2].tolist() == [True, False]
