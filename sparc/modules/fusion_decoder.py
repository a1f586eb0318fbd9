"""The fusion decoder graph: SFF, temporal memory, the decoder layers, the head and memory push.

Inputs and outputs are exactly `sparc.spec.fusion_decoder_spec(cfg)` (positional, in spec order).
Queries are the `num_queries` learned 3D queries followed by the first `num_propagated` memory entries;
the remaining memory entries are extra keys of local self-attention. Rows of the per-frame conditioning
tensors are ordered [learned queries; memory queue], so rows [:Q] are the queries and rows [Q:] the
memory keys. Reference points are normalised to the point-cloud range and refined layer by layer.
"""

from __future__ import annotations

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

    def forward(self, img_feats_s16, img_feats_s32, radar_feats, radar_points, radar_valid, ego2img,
                mem_embed, mem_ref, mem_vel, mem_age, mem_pose, ego_delta, dt, prev_exists):
        cfg, coder = self.cfg, self.head.coder
        feats = self.sff([img_feats_s16, img_feats_s32], radar_feats, radar_points, radar_valid, ego2img)
        mem = propagate(MemoryState(mem_embed, mem_ref, mem_vel, mem_age, mem_pose), ego_delta, dt,
                        prev_exists)
        query, ref, pos_cond, valid, ctx = self._prepare(feats, radar_feats, radar_points, radar_valid,
                                                         ego2img, mem)
        for layer, reg in zip(self.layers, self.head.reg_branches):
            query = layer(query, self._position(ref, pos_cond), coder.denormalise(ref), ctx)
            code = reg(query)  # (Q, 10)
            ref = coder.refine(code, ref)  # (Q, 3): this layer's centre, the next layer's reference
        scores = torch.sigmoid(self.head.cls_branches[-1](query).float()) * valid[:, None].float()  # (Q, K)
        boxes = coder.decode(code, ref)  # (Q, 9)
        dets = decode_detections(coder, scores, boxes, cfg.num_detections)
        new_mem = push(mem, query, boxes[:, :3], boxes[:, 7:9], scores.max(dim=1).values, cfg.num_propagated)
        return (*dets, *new_mem)

    def _prepare(self, feats, radar_feats, radar_points, radar_valid, ego2img, mem: MemoryState):
        """Per-frame queries and context: (query [Q, C], ref [Q, 3] normalised, (gamma, beta, time)
        [Q + M_keys, C] for positions, query validity [Q], FrameContext)."""
        nq, q_total, coder = self.cfg.num_queries, self.num_total, self.head.coder
        code = self.temporal.codes(mem, nq)  # (Nq + M, 180)
        dtype = self.reference_points.weight.dtype
        content = self.temporal.content(torch.zeros(nq, self.cfg.embed_dims, dtype=dtype, device=mem.ref.device), mem, code)
        gamma, beta, time = self.temporal.pos_condition(mem, nq, code)  # (Nq + M, C) each
        ref_all = torch.cat([self.reference_points.weight.float(), coder.normalise(mem.ref)], dim=0)
        xyz_all = torch.cat([coder.denormalise(self.reference_points.weight), mem.ref.float()], dim=0)
        valid_all = torch.cat([torch.ones(nq, dtype=torch.bool, device=mem.ref.device), memory_valid(mem)], dim=0)  # (Nq + M,)
        nbr_idx, nbr_valid = find_neighbours(xyz_all[:q_total], xyz_all, valid_all, self.cfg.lsa_k)
        key_pos = self._position(ref_all[q_total:], (gamma[q_total:], beta[q_total:], time[q_total:]))
        radar_xyz = radar_points[:, :3].float()  # (P, 3)
        ctx = FrameContext(
            radar=self.radar_tokens(radar_feats, radar_points),
            radar_pos=self.pos_embed(coder.normalise(radar_xyz)), radar_xyz=radar_xyz,
            radar_valid=radar_valid, table=feature_table(feats), ego2img=ego2img.float(),
            mem_key=content[q_total:], mem_key_pos=key_pos, nbr_idx=nbr_idx, nbr_valid=nbr_valid)
        pos_cond = (gamma[:q_total], beta[:q_total], time[:q_total])
        return content[:q_total], ref_all[:q_total], pos_cond, valid_all[:q_total], ctx

    def _position(self, ref: torch.Tensor, cond) -> torch.Tensor:
        """Positional embedding [R, C] of normalised points: MLN(pos_embed(ref)) + time embedding."""
        gamma, beta, time = cond
        return self.temporal.pos_mln.modulate(self.pos_embed(ref), gamma, beta) + time
