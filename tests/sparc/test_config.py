import pytest

from sparc.config import PRESETS, ConfigError, SpaRCConfig, get_config, reduced_config


@pytest.mark.parametrize(
    "name,depth,layers,queries,blocks,size",
    [
        ("tiny", 18, 4, 300, 2, (256, 704)),
        ("small", 50, 4, 300, 2, (256, 704)),
        ("base", 50, 6, 644, 3, (256, 704)),
        ("large", 101, 6, 644, 4, (512, 1408)),
    ],
)
def test_presets_match_paper_model_configurations(name, depth, layers, queries, blocks, size):
    cfg = get_config(name)
    assert (
        cfg.backbone_depth,
        cfg.num_decoder_layers,
        cfg.num_queries,
        cfg.radar.num_stages,
        cfg.image_size,
    ) == (depth, layers, queries, blocks, size)
    assert cfg.sff_k == 16 and cfg.lsa_k == 32 and cfg.embed_dims == 256 and cfg.fpn_strides == (16, 32)


def test_tiny_drops_serialization():
    assert get_config("tiny").radar.mode == "neighbour"
    assert all(get_config(n).radar.mode == "ptv3" for n in ("small", "base", "large"))


def test_truckscenes_preset_scales_range_and_queries():
    cfg = get_config("truckscenes")
    assert cfg.point_cloud_range[3] == 152.4 and cfg.num_queries == 1800 and cfg.num_classes == 12
    assert cfg.num_cams == 4


@pytest.mark.parametrize(
    "changes,field",
    [
        (dict(backbone_depth=42), "backbone_depth"),
        (dict(image_size=(250, 704)), "image_size"),
        (dict(num_propagated=5000), "num_propagated"),
        (dict(radar=dict(mode="voxel")), "radar.mode"),
        (dict(radar=dict(num_stages=5)), "num_stages"),
    ],
)
def test_invalid_values_raise_config_error_naming_the_field(changes, field):
    with pytest.raises(ConfigError, match=field.split(".")[-1]):
        get_config("base", **changes)


def test_unknown_variant_lists_presets():
    with pytest.raises(ConfigError, match="tiny"):
        get_config("huge")


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_config_dict_round_trips(name):
    cfg = reduced_config(name)
    assert SpaRCConfig.from_dict(cfg.to_dict()) == cfg


def test_from_dict_rejects_unknown_fields():
    d = get_config("tiny").to_dict()
    d["bogus"] = 1
    with pytest.raises(ConfigError, match="bogus"):
        SpaRCConfig.from_dict(d)


@pytest.mark.parametrize("views", [0, 7])
def test_max_views_per_point_outside_one_to_num_cams_is_a_config_error(views):
    with pytest.raises(ConfigError, match=r"max_views_per_point=\d: .* must be in 1..num_cams=6"):
        get_config("tiny", max_views_per_point=views)


def test_max_views_per_point_defaults_to_the_two_views_sampled_before_the_field():
    assert all(cfg.max_views_per_point == 2 for cfg in PRESETS.values())


@pytest.mark.parametrize("cams", [("CAM_FRONT",), ("CAM_FRONT", "CAM_BACK")])
def test_config_dict_without_max_views_per_point_loads_with_the_cap_it_had(cams):
    # A checkpoint's or manifest's config from before the field: two views, one on a one-camera rig.
    d = reduced_config("tiny", num_cams=len(cams), camera_names=cams, max_views_per_point=1).to_dict()
    del d["max_views_per_point"]
    assert SpaRCConfig.from_dict(d).max_views_per_point == min(2, len(cams))
