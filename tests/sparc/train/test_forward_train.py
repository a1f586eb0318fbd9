import torch

from sparc.config import reduced_config
from sparc.model import SpaRC
from sparc.modules.head import decode_detections


def test_forward_train_last_layer_equals_the_export_forward():
    torch.manual_seed(0)
    cfg = reduced_config("tiny", num_decoder_layers=2)
    model = SpaRC(cfg).eval()
    n, (h, w) = cfg.num_cams, cfg.image_size
    gen = torch.Generator().manual_seed(1)
    images = torch.randint(0, 256, (n, h, w, 3), dtype=torch.uint8, generator=gen)
    points = torch.randn(cfg.max_radar_points, 7, generator=gen) * torch.tensor([20, 20, 1, 1, 1, 1, 0.1])
    valid = torch.rand(cfg.max_radar_points, generator=gen) > 0.3
    ego2img = torch.eye(4).repeat(n, 1, 1)
    ego2img[:, :2, :] += torch.randn(n, 2, 4, generator=gen)
    state = model.initial_state()
    frame = {
        "images": images,
        "radar_points": points,
        "radar_valid": valid,
        "ego2img": ego2img,
        "ego_delta": torch.eye(4),
        "dt": torch.zeros(1),
        "prev_exists": torch.zeros(1),
    }
    with torch.no_grad():
        _, new_state = model(frame, state)
        f16, f32 = model.camera(images)
        rf = model.radar(points, valid)
        out = model.decoder.forward_train(
            f16,
            f32,
            rf,
            points,
            valid,
            ego2img,
            *new_state.values(),
            torch.eye(4),
            torch.zeros(1),
            torch.ones(1),
        )
    frame["prev_exists"] = torch.ones(1)  # the second frame: memory entries are queries and keys
    with torch.no_grad():
        dets2, new_state2 = model(frame, new_state)
    assert out.logits.shape == (2, cfg.num_queries + cfg.num_propagated, cfg.num_classes)
    scores = torch.sigmoid(out.logits[-1]) * out.valid[:, None]
    c = out.codes[-1]
    boxes = torch.cat([c[:, :3], c[:, 3:6].exp(), torch.atan2(c[:, 6:7], c[:, 7:8]), c[:, 8:10]], dim=1)
    top, labels, rows, box_valid = decode_detections(
        model.decoder.head.coder, scores, boxes, cfg.num_detections
    )
    torch.testing.assert_close(top, dets2["scores"])
    torch.testing.assert_close(labels, dets2["labels"])
    torch.testing.assert_close(rows, dets2["boxes"])
    for a, b in zip(out.new_mem, new_state2.values()):
        torch.testing.assert_close(a, b)
