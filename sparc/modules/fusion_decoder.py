"""The fusion decoder graph: SFF, temporal memory, the decoder layers, the head and memory push.

Inputs and outputs are exactly `sparc.spec.fusion_decoder_spec(cfg)` (positional, in spec order).
Queries are the `num_queries` learned 3D queries followed by the first `num_propagated` memory entries;
the remaining memory entries are extra keys of local self-attention. Rows of the per-frame conditioning
tensors are ordered [learned queries; memory queue], so rows [:Q] are the queries and rows [Q:] the
memory keys. Reference points are normalised to the point-cloud range and refined layer by layer.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

from sparc.config import SpaRCConfig
from sparc.modules.decoder_layer import DecoderLayer, FrameContext
from sparc.modules.embeddings import QueryPositionEmbedding
from sparc.modules.head import DetectionHead, decode_detections
from sparc.modules.lsa import find_neighbours
from sparc.modules.memory import MemoryState, TemporalEncoding, memory_valid, propagate, push
from sparc.modules.perspective import feature_table
from sparc.modules.rar import RadarTokens
from sparc.modules.sff import SparseFrustumFusion


class TrainOutputs(NamedTuple):
    """What `FusionDecoder.forward_train` returns (L decoder layers, Q queries per frame, K classes).

    logits [L, Q, K] raw class logits; codes [L, Q, 10] box codes in the loss's form (centre in metres,
    log w, log l, log h, sin, cos, vx, vy; see `BoxCoder.loss_code`); valid [Q] bool (False for queries of
    empty memory slots); new_mem: the memory after this frame, as `forward` pushes it (not detached)."""

    logits: torch.Tensor
    codes: torch.Tensor
    valid: torch.Tensor
    new_mem: MemoryState


class FusionDecoder(nn.Module):
    def __init__(self, cfg: SpaRCConfig):
        super().__init__()
        self.cfg = cfg
        c = cfg.embed_dims
        self.sff = SparseFrustumFusion(cfg)
        self.temporal = TemporalEncoding(cfg)
        self.reference_points = nn.Embedding(cfg.num_queries, 3)
        nn.init.uniform_(self.reference_points.weight, 0.0, 1.0)
        self.pos_embed = QueryPositionEmbedding(c)
        self.radar_tokens = RadarTokens(cfg)
        self.layers = nn.ModuleList(DecoderLayer(cfg) for _ in range(cfg.num_decoder_layers))
        self.head = DetectionHead(cfg)
        self.num_total = cfg.num_queries + cfg.num_propagated  # queries per frame

    def forward(
        self,
        img_feats_s16,
        img_feats_s32,
        radar_feats,
        radar_points,
        radar_valid,
        ego2img,
        mem_embed,
        mem_ref,
        mem_vel,
        mem_age,
        mem_pose,
        ego_delta,
        dt,
        prev_exists,
    ):
        cfg, coder = self.cfg, self.head.coder
        feats = self.sff([img_feats_s16, img_feats_s32], radar_feats, radar_points, radar_valid, ego2img)
        mem = propagate(
            MemoryState(mem_embed, mem_ref, mem_vel, mem_age, mem_pose), ego_delta, dt, prev_exists
        )
        query, ref, pos_cond, valid, ctx = self._prepare(
            feats, radar_feats, radar_points, radar_valid, ego2img, mem
        )
        lost = []
        for layer, reg in zip(self.layers, self.head.reg_branches):
            query, layer_lost = layer(query, self._position(ref, pos_cond), coder.denormalise(ref), ctx)
            lost.append(layer_lost)  # (Q,)
            code = reg(query)  # (Q, 10)
            ref = coder.refine(code, ref)  # (Q, 3): this layer's centre, the next layer's reference
        scores = torch.sigmoid(self.head.cls_branches[-1](query).float()) * valid[:, None].float()  # (Q, K)
        boxes = coder.decode(code, ref)  # (Q, 9)
        dets = decode_detections(coder, scores, boxes, cfg.num_detections)
        new_mem = push(
            mem, query, boxes[:, :3], boxes[:, 7:9], scores.max(dim=1).values, valid, cfg.num_propagated
        )
        views_dropped = torch.stack(lost).masked_fill(~valid, 0).sum().reshape(1)  # (L, Q) -> (1,)
        return (*dets, views_dropped, *new_mem)

    def forward_train(
        self,
        img_feats_s16,
        img_feats_s32,
        radar_feats,
        radar_points,
        radar_valid,
        ego2img,
        mem_embed,
        mem_ref,
        mem_vel,
        mem_age,
        mem_pose,
        ego_delta,
        dt,
        prev_exists,
    ) -> TrainOutputs:
        """The same layers as `forward`, keeping every layer's raw predictions for the losses.

        Same inputs as `forward`. Reference points are detached between layers (DETR3D's iterative
        refinement: each layer's regression is trained against the targets, not through later layers),
        which changes gradients only; the values equal `forward`'s."""
        coder = self.head.coder
        feats = self.sff([img_feats_s16, img_feats_s32], radar_feats, radar_points, radar_valid, ego2img)
        mem = propagate(
            MemoryState(mem_embed, mem_ref, mem_vel, mem_age, mem_pose), ego_delta, dt, prev_exists
        )
        query, ref, pos_cond, valid, ctx = self._prepare(
            feats, radar_feats, radar_points, radar_valid, ego2img, mem
        )
        logits, codes = [], []
        for layer, reg, cls in zip(self.layers, self.head.reg_branches, self.head.cls_branches):
            query, _ = layer(query, self._position(ref, pos_cond), coder.denormalise(ref), ctx)
            code = reg(query)  # (Q, 10)
            new_ref = coder.refine(code, ref)  # (Q, 3) normalised
            logits.append(cls(query).float())  # (Q, K)
            codes.append(coder.loss_code(code, new_ref))  # (Q, 10)
            ref = new_ref.detach()
        scores = torch.sigmoid(logits[-1]) * valid[:, None].float()  # (Q, K)
        boxes = coder.decode(code, new_ref)  # (Q, 9)
        new_mem = push(
            mem, query, boxes[:, :3], boxes[:, 7:9], scores.max(dim=1).values, valid, self.cfg.num_propagated
        )
        return TrainOutputs(torch.stack(logits), torch.stack(codes), valid, new_mem)

    def _prepare(self, feats, radar_feats, radar_points, radar_valid, ego2img, mem: MemoryState):
        """Per-frame queries and context: (query [Q, C], ref [Q, 3] normalised, position condition
        (gamma, beta, time) [Q, C] each, query validity [Q] bool, FrameContext)."""
        q_total, coder = self.num_total, self.head.coder
        content, ref_all, xyz_all, valid_all, cond = self._queries_and_memory(mem)
        nbr_idx, nbr_valid = find_neighbours(xyz_all[:q_total], xyz_all, valid_all, self.cfg.lsa_k)
        radar_xyz = radar_points[:, :3].float()  # (P, 3)
        ctx = FrameContext(
            radar=self.radar_tokens(radar_feats, radar_points),
            radar_pos=self.pos_embed(coder.normalise(radar_xyz)),
            radar_xyz=radar_xyz,
            radar_valid=radar_valid,
            table=feature_table(feats),
            ego2img=ego2img.float(),
            mem_key=content[q_total:],
            mem_key_pos=self._position(ref_all[q_total:], [c[q_total:] for c in cond]),
            nbr_idx=nbr_idx,
            nbr_valid=nbr_valid,
        )
        pos_cond = [c[:q_total] for c in cond]
        return content[:q_total], ref_all[:q_total], pos_cond, valid_all[:q_total], ctx

    def _queries_and_memory(self, mem: MemoryState):
        """Rows [learned queries; memory queue]: content [R, C] (after the MLN), normalised reference
        [R, 3], metres [R, 3], validity [R] bool, and (gamma, beta, time) [R, C] for positions."""
        nq, coder, device = self.cfg.num_queries, self.head.coder, mem.ref.device
        code = self.temporal.codes(mem, nq)  # (Nq + M, 180)
        zeros = torch.zeros(nq, self.cfg.embed_dims, dtype=self.reference_points.weight.dtype, device=device)
        content = self.temporal.content(zeros, mem, code)  # (Nq + M, C): learned content starts at zero
        learned = self.reference_points.weight  # (Nq, 3) normalised
        ref_all = torch.cat([learned.float(), coder.normalise(mem.ref)], dim=0)
        xyz_all = torch.cat([coder.denormalise(learned), mem.ref.float()], dim=0)
        valid_all = torch.cat([torch.ones(nq, dtype=torch.bool, device=device), memory_valid(mem)], dim=0)
        return content, ref_all, xyz_all, valid_all, self.temporal.pos_condition(mem, nq, code)

    def _position(self, ref: torch.Tensor, cond) -> torch.Tensor:
        """Positional embedding [R, C] of normalised points: MLN(pos_embed(ref)) + time embedding."""
        gamma, beta, time_emb = cond
        return self.temporal.pos_mln.modulate(self.pos_embed(ref), gamma, beta) + time_emb
