"""Temporal memory (StreamPETR style): a fixed-length queue of past queries.

Before a frame, `propagate` moves the queue into the current reference frame by `ego_delta`
(previous -> current), ages it by `dt` and multiplies everything by `prev_exists` (0 at a scene start).
The first `num_propagated` entries then act as extra queries, the rest as extra keys of local
self-attention. After the frame, `push` prepends the top-`num_propagated` queries by score (age 0,
identity pose) and truncates the queue to `memory_len`.

An entry is *valid* when its pose's homogeneous corner is 1: `push` stores identity, `propagate` keeps
the corner (a rigid `ego_delta` has [3, 3] = 1), and both the initial zero state and `prev_exists = 0`
make it 0. Invalid entries are masked as keys and as detections (StreamPETR leaves zero entries in).
All memory arithmetic is float32.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

from sparc.config import SpaRCConfig
from sparc.modules.embeddings import MotionLayerNorm, nerf_encoding, sine_embed_1d
from sparc.ops import gather_rows, topk_gather

# Size of the motion code (vx, vy, age, top 3x4 of the pose) before its NeRF encoding.
MOTION_CODE_DIMS = 2 + 1 + 12


class MemoryState(NamedTuple):
    """The memory queue: embed [M, C], ref [M, 3] metres, vel [M, 2] m/s, age [M, 1] s, pose [M, 4, 4]."""

    embed: torch.Tensor
    ref: torch.Tensor
    vel: torch.Tensor
    age: torch.Tensor
    pose: torch.Tensor


def propagate(
    state: MemoryState, ego_delta: torch.Tensor, dt: torch.Tensor, prev_exists: torch.Tensor
) -> MemoryState:
    """Moves the queue from the previous into the current reference frame, ages it, zeroes it at a
    scene start. ego_delta [4, 4], dt [1], prev_exists [1]."""
    delta = ego_delta.float()
    keep = prev_exists.float()  # (1,)
    rot, trans = delta[:3, :3], delta[:3, 3]  # (3, 3), (3,)
    ref = state.ref.float() @ rot.T + trans  # (M, 3)
    vel = state.vel.float() @ rot[:2, :2].T  # (M, 2): rotation about the vertical axis
    pose = torch.matmul(delta[None], state.pose.float())  # (M, 4, 4): entry frame -> current frame
    age = state.age.float() + dt.float()  # (M, 1)
    return MemoryState(
        state.embed * keep.to(state.embed.dtype), ref * keep, vel * keep, age * keep, pose * keep
    )


def memory_valid(state: MemoryState) -> torch.Tensor:
    """[M] bool: entries that hold a stored query (pose corner == 1, see module doc)."""
    return state.pose[:, 3, 3] > 0.5


def motion_code(vel: torch.Tensor, age: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
    """[R, 15] = (vx, vy, age, pose[:3, :4] flattened), the MLN condition before encoding."""
    return torch.cat([vel.float(), age.float(), pose[:, :3, :].reshape(-1, 12).float()], dim=1)


def push(
    state: MemoryState,
    embed: torch.Tensor,
    centre: torch.Tensor,
    vel: torch.Tensor,
    score: torch.Tensor,
    valid: torch.Tensor,
    k: int,
) -> MemoryState:
    """Prepends the k best queries of this frame and truncates to the queue length.

    embed [Q, C] last-layer features, centre [Q, 3] metres, vel [Q, 2], score [Q] max class score,
    valid [Q] bool (False for queries from empty memory slots). New entries get age 0 and identity
    pose; an invalid query that still gets picked (fewer than k valid queries) is stored invalid
    (zero pose).
    """
    m = state.embed.shape[0]
    geo = torch.cat([centre.float(), vel.float(), valid[:, None].float()], dim=1)  # (Q, 6)
    _, idx, top_geo = topk_gather(score.float(), geo, k)  # (k,), (k, 6)
    top_embed = gather_rows(embed, idx).float()  # (k, C)
    age = torch.zeros_like(top_geo[:, :1])  # (k, 1)
    eye = torch.eye(4, dtype=torch.float32, device=embed.device)[None]  # (1, 4, 4)
    pose = eye * top_geo[:, 5:6, None]  # (k, 4, 4): identity, zero if the query was invalid
    new = MemoryState(top_embed, top_geo[:, :3], top_geo[:, 3:5], age, pose)
    return MemoryState(*(torch.cat([n, old.float()[: m - k]], dim=0) for n, old in zip(new, state)))


class TemporalEncoding(nn.Module):
    """Motion and time conditioning of queries and memory (StreamPETR's MLNs and time embedding).

    Current queries use the motion code of a fresh entry (zero velocity and age, identity pose).
    `content` modulates query/memory embeddings once per frame; `pos_condition` returns the MLN
    parameters and the time embedding that every decoder layer applies to recomputed positions.
    """

    def __init__(self, cfg: SpaRCConfig):
        super().__init__()
        c = cfg.embed_dims
        c_dims = MOTION_CODE_DIMS * 2 * 6
        self.content_mln = MotionLayerNorm(c_dims, c)
        self.pos_mln = MotionLayerNorm(c_dims, c)
        self.time_embedding = nn.Sequential(nn.Linear(c, c), nn.LayerNorm(c))
        self.dims = c

    def codes(self, mem: MemoryState, num_queries: int) -> torch.Tensor:
        """NeRF-encoded motion codes of [num_queries fresh queries; all M memory entries], [Q + M, 180]."""
        fresh = torch.cat([torch.zeros(3), torch.eye(4)[:3].reshape(-1)]).to(mem.ref.device)  # (15,)
        mem_code = motion_code(mem.vel, mem.age, mem.pose)  # (M, 15)
        code = torch.cat([fresh[None].expand(num_queries, MOTION_CODE_DIMS), mem_code], dim=0)
        return nerf_encoding(code)  # (Q + M, 180)

    def content(self, query_content: torch.Tensor, mem: MemoryState, code: torch.Tensor):
        """MLN of [query_content [Q, C]; mem.embed [M, C]] under `code` -> [Q + M, C]."""
        x = torch.cat([query_content, mem.embed.to(query_content.dtype)], dim=0)
        return self.content_mln(x, code)

    def pos_condition(self, mem: MemoryState, num_queries: int, code: torch.Tensor):
        """(gamma, beta, time) [Q + M, C] each: pos = gamma * LN(pe) + beta + time."""
        gamma, beta = self.pos_mln.condition(code)
        ages = torch.cat([torch.zeros_like(mem.age[:1]).expand(num_queries, 1), mem.age.float()], dim=0)
        emb = sine_embed_1d(ages, self.dims).to(gamma.dtype)  # (Q + M, C)
        return gamma, beta, self.time_embedding(emb)
