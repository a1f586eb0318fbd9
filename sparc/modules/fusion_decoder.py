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
from sparc.modules.decoder_layer import DecoderLayer, FrameContext, LayerTerms
from sparc.modules.embeddings import QueryPositionEmbedding
from sparc.modules.head import DetectionHead, decode_detections
from sparc.modules.lsa import find_neighbours, grouped_neighbours, memory_keys
from sparc.modules.memory import MemoryState, TemporalEncoding, memory_valid, propagate, push
from sparc.modules.perspective import feature_table
from sparc.modules.rar import RadarTokens, radar_keys
from sparc.modules.sff import SparseFrustumFusion


class TrainOutputs(NamedTuple):
    """What `FusionDecoder.forward_train` returns (L decoder layers, Q queries per frame, K classes).

    logits [L, Q, K] raw class logits; codes [L, Q, 10] box codes in the loss's form (centre in metres,
    log w, log l, log h, sin, cos, vx, vy; see `BoxCoder.loss_code`); valid [Q] bool (False for queries of
    empty memory slots); new_mem: the memory after this frame, as `forward` pushes it (not detached);
    dn_logits [L, D, K], dn_codes [L, D, 10]: the D denoising queries' (None without denoising)."""

    logits: torch.Tensor
    codes: torch.Tensor
    valid: torch.Tensor
    new_mem: MemoryState
    dn_logits: torch.Tensor | None = None
    dn_codes: torch.Tensor | None = None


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
        for layer, reg, terms in zip(self.layers, self.head.reg_branches, ctx.layers):
            query, layer_lost = layer(
                query, self._position(ref, pos_cond), coder.denormalise(ref), ctx, terms
            )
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
        dn_ref=None,
        dn_group=None,
    ) -> TrainOutputs:
        """The same layers as `forward`, keeping every layer's raw predictions for the losses.

        Same inputs as `forward`. Reference points are detached between layers (DETR3D's iterative
        refinement: each layer's regression is trained against the targets, not through later layers),
        which changes gradients only; the values equal `forward`'s. dn_ref [D, 3] (normalised) and
        dn_group [D] add denoising queries (sparc.train.denoising) that no matching query attends to, so
        the matching queries' predictions and the memory are the same with or without them."""
        coder = self.head.coder
        feats = self.sff([img_feats_s16, img_feats_s32], radar_feats, radar_points, radar_valid, ego2img)
        mem = propagate(
            MemoryState(mem_embed, mem_ref, mem_vel, mem_age, mem_pose), ego_delta, dt, prev_exists
        )
        dn = None if dn_ref is None else (dn_ref, dn_group)
        query, ref, pos_cond, valid, ctx = self._prepare(
            feats, radar_feats, radar_points, radar_valid, ego2img, mem, dn
        )
        logits, codes = [], []
        heads = zip(self.head.reg_branches, self.head.cls_branches)
        for layer, (reg, cls), terms in zip(self.layers, heads, ctx.layers):
            query, _ = layer(query, self._position(ref, pos_cond), coder.denormalise(ref), ctx, terms)
            code = reg(query)  # (Q, 10)
            new_ref = coder.refine(code, ref)  # (Q, 3) normalised
            logits.append(cls(query).float())  # (Q, K)
            codes.append(coder.loss_code(code, new_ref))  # (Q, 10)
            ref = new_ref.detach()
        q = self.num_total  # rows [q:] are the denoising queries
        valid = valid[:q]
        scores = torch.sigmoid(logits[-1][:q]) * valid[:, None].float()  # (Q, K)
        boxes = coder.decode(code[:q], new_ref[:q])  # (Q, 9)
        new_mem = push(
            mem,
            query[:q],
            boxes[:, :3],
            boxes[:, 7:9],
            scores.max(dim=1).values,
            valid,
            self.cfg.num_propagated,
        )
        all_logits, all_codes = torch.stack(logits), torch.stack(codes)  # (L, Q + D, K), (L, Q + D, 10)
        if dn is None:
            return TrainOutputs(all_logits, all_codes, valid, new_mem)
        return TrainOutputs(
            all_logits[:, :q], all_codes[:, :q], valid, new_mem, all_logits[:, q:], all_codes[:, q:]
        )

    def _prepare(self, feats, radar_feats, radar_points, radar_valid, ego2img, mem: MemoryState, dn=None):
        """Per-frame queries and context: (query [Q, C], ref [Q, 3] normalised, position condition
        (gamma, beta, time) [Q, C] each, query validity [Q] bool, FrameContext). dn: (ref [D, 3], group
        [D]) of denoising queries, appended as rows [Q:] (training only, `_with_denoising`)."""
        q_total, coder = self.num_total, self.head.coder
        content, ref_all, xyz_all, valid_all, cond = self._queries_and_memory(mem)
        nbr = find_neighbours(xyz_all[:q_total], xyz_all, valid_all, self.cfg.lsa_k)
        query, ref, valid = content[:q_total], ref_all[:q_total], valid_all[:q_total]
        pos_cond = [c[:q_total] for c in cond]
        if dn is not None:
            query, ref, pos_cond, valid, nbr = self._with_denoising(
                query, ref, pos_cond, valid, nbr, xyz_all, valid_all, *dn
            )
        radar_xyz = radar_points[:, :3].float()  # (P, 3)
        radar, radar_pos = (
            self.radar_tokens(radar_feats, radar_points),
            self.pos_embed(coder.normalise(radar_xyz)),
        )
        mem_key, mem_key_pos = (
            content[q_total:],
            self._position(ref_all[q_total:], [c[q_total:] for c in cond]),
        )
        ctx = FrameContext(
            radar=radar,
            radar_pos=radar_pos,
            radar_xyz=radar_xyz,
            radar_valid=radar_valid,
            table=feature_table(feats),
            ego2img=ego2img.float(),
            mem_key=mem_key,
            mem_key_pos=mem_key_pos,
            nbr_idx=nbr[0],
            nbr_valid=nbr[1],
            layers=self._layer_terms(radar, radar_pos, radar_xyz, radar_valid, mem_key, mem_key_pos, ego2img),
        )
        return query, ref, pos_cond, valid, ctx

    def _layer_terms(self, radar, radar_pos, radar_xyz, radar_valid, mem_key, mem_key_pos, ego2img):
        """Every layer's per-frame terms (LayerTerms), hoisted out of the layer loop: the radar keys and
        values of all layers in one GEMM each, the memory keys' projections likewise, the camera terms."""
        radar_kv = radar_keys([layer.rar for layer in self.layers], radar, radar_pos, radar_xyz, radar_valid)
        mem_kv = memory_keys([layer.lsa for layer in self.layers], mem_key, mem_key_pos)
        cams = [layer.perspective.camera_term(ego2img.float()) for layer in self.layers]
        return [LayerTerms(*t) for t in zip(radar_kv, mem_kv, cams)]

    def _with_denoising(self, query, ref, pos_cond, valid, nbr, xyz_all, valid_all, dn_ref, dn_group):
        """Appends D denoising queries (the learned queries' content and motion code at the noisy
        reference points dn_ref [D, 3]) and their neighbours; the matching queries' neighbour indices
        move past the new rows, so they still see exactly the keys they saw without them."""
        q, d = self.num_total, dn_ref.shape[0]
        nbr_idx, nbr_valid = nbr  # (Q, k) into [queries; memory keys]
        nbr_idx = torch.where(nbr_idx >= q, nbr_idx + d, nbr_idx)  # (Q, k) into [queries; dn; memory keys]
        dn_idx, dn_valid = grouped_neighbours(
            self.head.coder.denormalise(dn_ref),
            dn_group,
            xyz_all[:q],
            valid_all[:q],
            xyz_all[q:],
            valid_all[q:],
            self.cfg.lsa_k,
        )  # (D, k) each
        query = torch.cat([query, query[:1].expand(d, -1)], dim=0)  # (Q + D, C): row 0 is a learned query
        pos_cond = [torch.cat([c, c[:1].expand(d, -1)], dim=0) for c in pos_cond]  # (Q + D, C) each
        ref = torch.cat([ref, dn_ref.float()], dim=0)  # (Q + D, 3)
        valid = torch.cat([valid, torch.ones(d, dtype=torch.bool, device=valid.device)], dim=0)  # (Q + D,)
        return query, ref, pos_cond, valid, (torch.cat([nbr_idx, dn_idx]), torch.cat([nbr_valid, dn_valid]))

    def _queries_and_memory(self, mem: MemoryState):
        """Rows [learned queries; memory queue]: content [R, C] (after the MLN), normalised reference
        [R, 3], metres [R, 3], validity [R] bool, and (gamma, beta, time) [R, C] for positions."""
        nq, coder, device = self.cfg.num_queries, self.head.coder, mem.ref.device
        # The learned queries share one content (zero) and one motion code (a fresh entry's), so their
        # rows of the content and of the position condition are computed once and repeated.
        code = self.temporal.codes(mem, 1)  # (1 + M, 180)
        zeros = torch.zeros(1, self.cfg.embed_dims, dtype=self.reference_points.weight.dtype, device=device)
        content = _repeat_first(self.temporal.content(zeros, mem, code), nq)  # (Nq + M, C)
        cond = [_repeat_first(c, nq) for c in self.temporal.pos_condition(mem, 1, code)]  # (Nq + M, C) each
        learned = self.reference_points.weight  # (Nq, 3) normalised
        ref_all = torch.cat([learned.float(), coder.normalise(mem.ref)], dim=0)
        xyz_all = torch.cat([coder.denormalise(learned), mem.ref.float()], dim=0)
        valid_all = torch.cat([torch.ones(nq, dtype=torch.bool, device=device), memory_valid(mem)], dim=0)
        return content, ref_all, xyz_all, valid_all, cond

    def _position(self, ref: torch.Tensor, cond) -> torch.Tensor:
        """Positional embedding [R, C] of normalised points: MLN(pos_embed(ref)) + time embedding."""
        gamma, beta, time_emb = cond
        return self.temporal.pos_mln.modulate(self.pos_embed(ref), gamma, beta) + time_emb


def _repeat_first(x: torch.Tensor, n: int) -> torch.Tensor:
    """[1 + M, C] -> [n + M, C]: row 0 repeated n times, then the rest."""
    return torch.cat([x[:1].expand(n, -1), x[1:]], dim=0)
