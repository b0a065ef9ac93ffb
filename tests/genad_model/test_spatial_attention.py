"""Spatial cross-attention samples only the cameras that see a query: it must equal the dense-masked form
(every camera sampled, invisible ones multiplied by 0), values and gradients."""
import torch

from genad_model.deformable_attention import deformable_sampling
from genad_model.spatial_attention import SpatialCrossAttention


def dense_reference(sca: SpatialCrossAttention, query, camera_tokens, feature_hw, anchor_uv, anchor_visible):
    b, n, d = query.shape
    cams, tokens = camera_tokens.shape[1], camera_tokens.shape[2]
    heads, z, per = sca.heads, sca.anchors, sca.points_per_anchor
    fh, fw = feature_hw
    offsets = sca.sampling_offsets(query).view(b, 1, n, heads, per, z, 2)
    weights = sca.attention_weights(query).view(b, 1, n, heads, per * z).softmax(-1)
    location = anchor_uv[:, :, :, None, None, :, :] + offsets / torch.tensor([fw, fh], dtype=query.dtype)
    location = location.reshape(b * cams, n, heads, 1, per * z, 2)
    weights = weights.expand(b, cams, n, heads, per * z).reshape(b * cams, n, heads, 1, per * z)
    value = sca.value_proj(camera_tokens).view(b * cams, tokens, heads, d // heads)
    sampled = deformable_sampling(value, [feature_hw], location, weights).view(b, cams, n, d)
    seen = anchor_visible.any(-1).to(query.dtype)
    averaged = (sampled * seen[..., None]).sum(1) / seen.sum(1).clamp(min=1.0)[..., None]
    return query + sca.output_proj(averaged)


def test_visible_pairs_only_equals_the_dense_masked_form():
    g = torch.Generator().manual_seed(0)
    b, n, d, cams, fh, fw, z = 2, 30, 16, 6, 5, 7, 4
    sca = SpatialCrossAttention(d, heads=2, anchors=z, points_per_anchor=2, dropout=0.0)
    torch.nn.init.normal_(sca.attention_weights.weight, std=0.5, generator=g)
    query = torch.randn(b, n, d, generator=g, requires_grad=True)
    tokens = torch.randn(b, cams, fh * fw, d, generator=g, requires_grad=True)
    uv = torch.rand(b, cams, n, z, 2, generator=g)
    visible = torch.rand(b, cams, n, z, generator=g) < 0.15        # some queries seen by no camera
    visible[1, 2] = False                                           # a camera that sees nothing
    out = sca(query, tokens, (fh, fw), uv, visible)
    ref = dense_reference(sca, query, tokens, (fh, fw), uv, visible)
    assert torch.allclose(out, ref, atol=1e-6)
    grads = torch.autograd.grad(out.square().sum(), [query, tokens, sca.sampling_offsets.weight])
    ref_grads = torch.autograd.grad(ref.square().sum(), [query, tokens, sca.sampling_offsets.weight])
    for a, r in zip(grads, ref_grads):
        assert torch.allclose(a, r, atol=1e-5)
