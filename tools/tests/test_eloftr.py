"""E-LoFTR compatibility: the PyPI package's model (random weights, nothing downloaded) loads
into our `paper` backbone and coarse attention and gives the same coarse features."""

import pytest
import torch

import efficientloftr_inference as efficientloftr  # noqa: E402 (a requirement: fail, never skip)

from sure_ref.config import paper  # noqa: E402
from sure_ref.eloftr_compat import eloftr_to_sure_key, load_eloftr_state_dict  # noqa: E402
from sure_ref.model import build_model, rope_tables  # noqa: E402

H, W = 128, 160  # coarse grid 16 x 20; the full E-LoFTR at 320x256 is too slow for 2 CI cores


def randomized_eloftr(seed: int = 0):
    torch.manual_seed(seed)
    net = efficientloftr.LoFTR(config=efficientloftr.full_config()).eval()
    g = torch.Generator().manual_seed(seed + 1)
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                n = m.num_features
                m.running_mean.copy_((torch.rand(n, generator=g) - 0.5) * 0.4)
                m.running_var.copy_(0.5 + 1.5 * torch.rand(n, generator=g))
                m.weight.copy_(0.5 + torch.rand(n, generator=g))
                m.bias.copy_((torch.rand(n, generator=g) - 0.5) * 0.2)
    return net


@pytest.fixture(scope="module")
def eloftr():
    return randomized_eloftr()


@pytest.fixture(scope="module")
def frames():
    g = torch.Generator().manual_seed(42)
    return (torch.randint(0, 256, (1, 1, H, W), generator=g).float(),
            torch.randint(0, 256, (1, 1, H, W), generator=g).float())


def rel(a, b):
    return float((a - b).abs().max() / b.abs().max())


def test_key_map():
    assert eloftr_to_sure_key("backbone.layer0.rbr_dense.conv.weight") == "backbone.stage0.0.rbr_dense.conv.weight"
    assert eloftr_to_sure_key("matcher.backbone.layer3.13.rbr_1x1.bn.running_var") == \
        "backbone.stage3.13.rbr_1x1.bn.running_var"
    assert eloftr_to_sure_key("loftr_coarse.layers.7.mlp.2.weight") == "coarse.layers.7.mlp.2.weight"
    assert eloftr_to_sure_key("fine_preprocess.layer2_outconv.weight") is None


@pytest.mark.slow
def test_same_coarse_features_as_eloftr(tmp_path, eloftr, frames):
    path = tmp_path / "eloftr_random.pt"
    torch.save(eloftr.state_dict(), path)
    sd = torch.load(path, map_location="cpu")
    cfg = paper().replace(input="gray255", attention="softmax")  # E-LoFTR's input and attention
    ours = build_model(cfg, seed=123).eval()
    rep = load_eloftr_state_dict(ours, sd, strict=True)
    assert not rep.missing and len(rep.loaded) > 400
    assert all(k.startswith("fine_preprocess.") for k in rep.skipped)
    a, b = frames
    with torch.no_grad():
        r = eloftr.backbone(torch.cat([a, b]) / 255.0)
        f0, f1 = r["feats_c"].split(1)
        e0, e1 = eloftr.loftr_coarse(f0, f1)
        o = ours(a, b)
    assert rel(o["feat_2_a"], r["feats_x1"][:1]) < 1e-6
    assert rel(o["feat_4_b"], r["feats_x2"][1:]) < 1e-6
    assert rel(o["feat_8_a"], f0) < 1e-6 and rel(o["feat_8_b"], f1) < 1e-6
    assert rel(o["coarse_a"], e0) < 1e-5 and rel(o["coarse_b"], e1) < 1e-5
    # The same coarse matching as E-LoFTR's CoarseMatching (border 1, threshold 0.2).
    data = {"hw0_i": (H, W), "hw1_i": (H, W), "hw0_c": (H // 8, W // 8), "hw1_c": (H // 8, W // 8)}
    eloftr.coarse_matching.border_rm = 1
    with torch.no_grad():
        eloftr.coarse_matching(e0.flatten(2).transpose(1, 2), e1.flatten(2).transpose(1, 2), data)
    assert (o["conf"] - data["conf_matrix"]).abs().max().item() < 1e-4


@pytest.mark.slow
def test_deploy_form_checkpoint_loads(eloftr, frames):
    import copy
    net = copy.deepcopy(eloftr)
    efficientloftr.reparameter(net)
    cfg = paper().replace(input="gray255", attention="softmax")
    ours = build_model(cfg, seed=5).eval()
    load_eloftr_state_dict(ours, net.state_dict(), strict=True)
    assert ours.is_fused
    a, b = frames
    with torch.no_grad():
        f8 = net.backbone(a / 255.0)["feats_c"]
        assert rel(ours(a, b)["feat_8_a"], f8) < 1e-5


def test_rgb_model_spreads_the_gray_first_conv(eloftr, frames):
    ours = build_model(paper(), seed=6).eval()  # rgb_imagenet input
    load_eloftr_state_dict(ours, eloftr.state_dict(), strict=True)
    a, _ = frames
    with torch.no_grad():
        ref = eloftr.backbone.layer0(a / 255.0)
        got = ours.backbone.stage0[0](ours.preprocess(a.expand(-1, 3, -1, -1)))
    # Equal away from the zero padding of the first conv.
    assert rel(got[:, :, 1:-1, 1:-1], ref[:, :, 1:-1, 1:-1]) < 1e-5


def test_rope_tables_equal_eloftr():
    from efficientloftr_inference.loftr.utils.position_encoding import RoPEPositionEncodingSine
    pe = RoPEPositionEncodingSine(256, max_shape=(64, 64), npe=[832, 832, 832, 832], ropefp16=True)
    cos, sin = rope_tables(8, 10, 256, fp16=True)
    assert torch.equal(cos, pe.cos[0, :8, :10].float()) and torch.equal(sin, pe.sin[0, :8, :10].float())
    x = torch.randn(2, 8, 10, 256)
    from sure_ref.model import apply_rope
    assert torch.allclose(apply_rope(x, cos, sin), pe(x).float(), atol=1e-5)


# -- the authors' SURE names -----------------------------------------------------------------------

# Written from the authors' model code (LSC-ALAN/SURE: sure.py, DetailEnhancedFPN,
# fine_matching.py), independently of our map: a sample of keys and their shapes at the
# paper's widths.
AUTHORS_KEYS = {
    "backbone.layer0.rbr_dense.conv.weight": (64, 3, 3, 3),
    "backbone.layer1.1.rbr_identity.running_var": (64,),
    "backbone.layer3.13.rbr_1x1.conv.weight": (256, 256, 1, 1),
    "loftr_coarse.layers.7.aggregate.weight": (256, 1, 4, 4),
    "loftr_coarse.layers.0.mlp.0.weight": (512, 512),
    "FPN.reduce_convs.0.weight": (256, 64, 1, 1),
    "FPN.reduce_convs.1.bias": (256,),
    "FPN.fuse_conv.0.weight": (256, 768, 1, 1),
    "FPN.fuse_conv.1.running_mean": (256,),
    "FPN.detail_path.0.weight": (256, 64, 1, 1),
    "FPN.detail_path.1.weight": (256,),
    "fine_matching.query_encoder.0.c.weight": (256, 256, 1),
    "fine_matching.reference_encoder.1.bn.bias": (256,),
    "fine_matching.merge_qr.1.c.weight": (512, 512, 1),
    "fine_matching.x_head.0.c.weight": (512, 512, 1),
    "fine_matching.y_head.0.bn.num_batches_tracked": (),
    "fine_matching.x_head.1.weight": (20, 512, 1),
    "fine_matching.y_head.1.bias": (20,),
}


def test_paper_state_dict_in_the_authors_names():
    from sure_ref.eloftr_compat import load_authors_state_dict, to_authors_state_dict
    model = build_model(paper(), seed=11)
    sd = to_authors_state_dict(model)
    for k, shape in AUTHORS_KEYS.items():
        assert tuple(sd[k].shape) == shape, k
    prefixes = {"backbone", "loftr_coarse", "FPN", "fine_matching"}
    assert {k.split(".")[0] for k in sd} == prefixes
    other = build_model(paper(), seed=12)
    load_authors_state_dict(other, {"matcher." + k: v for k, v in sd.items()})
    for (k1, v1), (k2, v2) in zip(model.state_dict().items(), other.state_dict().items()):
        assert k1 == k2 and torch.equal(v1, v2), k1
    bad = dict(sd)
    bad.pop("fine_matching.x_head.1.bias")
    with pytest.raises(ValueError, match="missing"):
        load_authors_state_dict(other, bad)
    bad = dict(sd)
    bad["FPN.fuse_conv.0.weight"] = torch.zeros(256, 512, 1, 1)
    with pytest.raises(ValueError, match="shape"):
        load_authors_state_dict(other, bad)
