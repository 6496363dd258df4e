"""`SpatialReadout`: trainable, instruction-conditioned keypoints — where in each camera's grid (the cached 8x8
tokens, or with `fine` the vision tower's stride-8 16x16 map) the things the instruction names are — as extra
tokens for the action expert.

The frozen prefix says what each visual token shows, but the expert cannot regress a position from it:
values carry no coordinates and the connector is frozen (notes/results-history.md, "Why PickPlace fails"). As a
spatial softmax does (Levine et al.; LeRobot's Diffusion Policy), each keypoint takes a softmax over the
grid cells and returns their expected (x, y); here its query is also conditioned on the instruction
(attention over the last kept LM layer's values at the instruction tokens), so one keypoint can follow
"the red cube" and another "the blue bowl". Each token is (x, y) and the softmax-weighted feature,
plus an embedding saying which camera and keypoint it is.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from smolmem.policy.attention import attention
from smolmem.policy.backbone import TOKENS_PER_FRAME, PrefixEncoding


def grid_coordinates(side: int = 8) -> Tensor:
    """(side * side, 2): each cell's centre (x, y) in [-1, 1], raster order (row-major, as the visual tokens)."""
    c = torch.linspace(-1.0, 1.0, side)
    ys, xs = torch.meshgrid(c, c, indexing="ij")
    return torch.stack([xs.flatten(), ys.flatten()], dim=1)


def instruction_values(enc: PrefixEncoding) -> tuple[Tensor, Tensor]:
    """The last kept LM layer's values at the instruction tokens (B, L, kv_dim) and their mask (B, L).

    Prefix order is images (64 per camera), the state token, then the instruction."""
    start = enc.camera_mask.shape[1] * TOKENS_PER_FRAME + 1
    v = enc.layer_kv[-1][1]  # (B, kv_heads, T, head_dim)
    v = v[:, :, start:].transpose(1, 2).flatten(2)
    return v, enc.prefix_mask[:, start:]


class SpatialReadout(nn.Module):
    def __init__(self, feature_dim: int, lang_dim: int, out_dim: int, num_cameras: int, keypoints: int = 8,
                 width: int = 128, heads: int = 4, side: int = 8, fine: bool = False):
        super().__init__()
        self.keypoints, self.width, self.heads, self.fine = keypoints, width, heads, fine
        self.feat_norm = nn.LayerNorm(feature_dim)
        self.lang_norm = nn.LayerNorm(lang_dim)
        self.lang_k = nn.Linear(lang_dim, width, bias=False)
        self.lang_v = nn.Linear(lang_dim, width, bias=False)
        self.queries = nn.Parameter(torch.randn(keypoints, width) * width**-0.5)
        self.query_out = nn.Linear(width, width)
        self.cell_k = nn.Linear(feature_dim, width, bias=False)
        self.cell_v = nn.Linear(feature_dim, width, bias=False)
        self.out = nn.Sequential(nn.Linear(width + 2, out_dim), nn.GELU(), nn.Linear(out_dim, out_dim))
        self.slot = nn.Parameter(torch.randn(num_cameras, keypoints, out_dim) * 0.02)
        self.register_buffer("coords", grid_coordinates(side), persistent=False)

    def conditioned_queries(self, lang: Tensor, lang_mask: Tensor) -> Tensor:
        """(B, K, width): each keypoint's learned query plus what it reads from the instruction."""
        b = lang.shape[0]
        lang = self.lang_norm(lang.float())
        split = (b, -1, self.heads, self.width // self.heads)
        q = self.queries.expand(b, -1, -1).reshape(split).transpose(1, 2)
        k = self.lang_k(lang).reshape(split).transpose(1, 2)
        v = self.lang_v(lang).reshape(split).transpose(1, 2)
        read = attention(q, k, v, lang_mask.bool()).transpose(1, 2).reshape(b, -1, self.width)
        return self.queries + self.query_out(read)

    def forward(self, enc: PrefixEncoding) -> tuple[Tensor, Tensor, Tensor]:
        """Tokens (B, C*K, out_dim), their mask (B, C*K) and the keypoints (B, C, K, 2) in [-1, 1]."""
        grid = enc.fine_features if self.fine else enc.visual_features
        feats = self.feat_norm(grid.float())  # (B, C, side * side, F)
        b, c = feats.shape[:2]
        q = self.conditioned_queries(*instruction_values(enc))  # (B, K, W)
        logits = torch.einsum("bkw,bcnw->bckn", q, self.cell_k(feats)) * self.width**-0.5
        weights = logits.softmax(-1)  # over the cells of each camera
        xy = weights @ self.coords  # (B, C, K, 2)
        seen = weights @ self.cell_v(feats)  # (B, C, K, W)
        tokens = self.out(torch.cat([seen, xy], dim=-1)) + self.slot[:c]
        mask = enc.camera_mask[:, :, None].expand(b, c, self.keypoints)
        return tokens.flatten(1, 2), mask.reshape(b, -1), xy
