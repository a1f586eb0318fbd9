"""The export manifest: round trip, interface check against sparc.spec, clear errors on bad dirs."""

import json
import subprocess
import sys

import pytest

from sparc.config import reduced_config
from sparc.runtime.engine.manifest import MANIFEST_NAME, Manifest, ManifestError
from sparc.runtime.engine.manifest_write import write_manifest
from sparc.spec import BUCKET_GRAPHS, GRAPH_NAMES, bucket_config, graph_specs


def _export_dir(tmp_path, precisions=("fp32", "fp16"), cfg=None):
    cfg = cfg or reduced_config("tiny")
    files = {}
    for prec in precisions:
        (tmp_path / prec).mkdir(exist_ok=True)
        files[prec] = {}
        for g in GRAPH_NAMES:
            rel = f"{prec}/{g}.onnx"
            (tmp_path / rel).write_bytes(f"graph {g} {prec}".encode())
            files[prec][g] = rel
    kept = {"fp16": [{"node": "n1", "op_type": "Softmax", "reason": "max abs 3e-2 in fp16"}]}
    write_manifest(
        tmp_path,
        cfg=cfg,
        graph_files=files,
        checkpoint_path="ck.pt",
        checkpoint_sha256="ab",
        opset=18,
        ops_mode="custom",
        kept_fp32=kept,
        custom_ops=[{"domain": "sparc", "name": "KNN", "graphs": ["fusion_decoder"]}],
        tools={"onnx": "1.23"},
    )
    return cfg


def test_manifest_round_trips_config_and_specs(tmp_path):
    cfg = _export_dir(tmp_path)
    m = Manifest.load(tmp_path)
    assert m.config == cfg and m.variant == cfg.name and m.opset == 18 and m.ops_mode == "custom"
    assert m.precisions == ["fp32", "fp16"]
    for prec in m.precisions:
        assert m.graph_specs(prec) == graph_specs(cfg, prec)
        assert m.recorded_spec("fusion_decoder", prec) == graph_specs(cfg, prec)["fusion_decoder"]
    assert m.kept_fp32("fp16")[0]["op_type"] == "Softmax" and m.kept_fp32("fp32") == []
    assert m.custom_ops[0]["name"] == "KNN"
    assert m.graph_path("radar_encoder", "fp16") == tmp_path / "fp16" / "radar_encoder.onnx"
    m.verify_files()


def test_stale_interface_asks_for_reexport(tmp_path):
    _export_dir(tmp_path)
    data = json.loads((tmp_path / MANIFEST_NAME).read_text())
    data["precisions"]["fp32"]["graphs"]["radar_encoder"]["outputs"][0]["shape"][1] += 1
    (tmp_path / MANIFEST_NAME).write_text(json.dumps(data))
    m = Manifest.load(tmp_path)
    with pytest.raises(ManifestError, match="[Rr]e-export"):
        m.graph_spec("radar_encoder", "fp32")


def test_missing_manifest_is_a_clear_error(tmp_path):
    with pytest.raises(ManifestError, match="not a complete sparc-export directory"):
        Manifest.load(tmp_path)


def test_unsupported_format_version_is_rejected(tmp_path):
    _export_dir(tmp_path)
    data = json.loads((tmp_path / MANIFEST_NAME).read_text())
    data["format_version"] = 99
    (tmp_path / MANIFEST_NAME).write_text(json.dumps(data))
    with pytest.raises(ManifestError, match="format_version"):
        Manifest.load(tmp_path)


def test_modified_graph_file_fails_hash_check(tmp_path):
    _export_dir(tmp_path)
    (tmp_path / "fp32" / "camera_backbone.onnx").write_bytes(b"tampered")
    with pytest.raises(ManifestError, match="SHA-256"):
        Manifest.load(tmp_path).verify_files()


def test_missing_graph_file_is_reported(tmp_path):
    _export_dir(tmp_path, precisions=("fp32",))
    (tmp_path / "fp32" / "fusion_decoder.onnx").unlink()
    m = Manifest.load(tmp_path)
    with pytest.raises(ManifestError, match="missing"):
        m.graph_path("fusion_decoder", "fp32")
    with pytest.raises(ManifestError, match="not exported"):
        m.graph_path("fusion_decoder", "fp16")


def test_manifest_and_kernels_do_not_import_torch():
    code = (
        "import sys, sparc.runtime.engine.manifest, sparc.runtime.engine.backends.custom_ops; "
        "sys.exit(1 if 'torch' in sys.modules else 0)"
    )
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def _bucket_export(tmp_path, sizes=(64, 128)):
    """A fake export (files are placeholders) with radar buckets in fp32."""
    cfg = _export_dir(tmp_path, precisions=("fp32",))
    buckets = {}
    for points in sizes:
        (tmp_path / "fp32" / f"p{points}").mkdir()
        buckets[points] = {}
        for g in BUCKET_GRAPHS:
            rel = f"fp32/p{points}/{g}.onnx"
            (tmp_path / rel).write_bytes(f"graph {g} {points}".encode())
            buckets[points][g] = rel
    files = {"fp32": {g: f"fp32/{g}.onnx" for g in GRAPH_NAMES}}
    write_manifest(tmp_path, cfg=cfg, graph_files=files, radar_buckets={"fp32": buckets})
    return cfg


def test_radar_buckets_round_trip_with_their_interfaces(tmp_path):
    cfg = _bucket_export(tmp_path)
    m = Manifest.load(tmp_path)
    assert m.radar_buckets("fp32") == (64, 128)
    for g in BUCKET_GRAPHS:
        assert m.graph_spec(g, "fp32", 64) == graph_specs(bucket_config(cfg, 64))[g]
        assert m.graph_path(g, "fp32", 128) == tmp_path / "fp32" / "p128" / f"{g}.onnx"
    assert m.graph_spec("radar_encoder", "fp32", 64).inputs[0].shape == (64, 7)
    m.verify_files()


def test_an_export_without_radar_buckets_lists_none(tmp_path):
    _export_dir(tmp_path)
    assert Manifest.load(tmp_path).radar_buckets("fp32") == ()


def test_a_missing_radar_bucket_names_the_flag_that_exports_it(tmp_path):
    _bucket_export(tmp_path)
    with pytest.raises(ManifestError, match="--radar-buckets 32"):
        Manifest.load(tmp_path).graph_path("fusion_decoder", "fp32", 32)


def test_a_modified_bucket_graph_fails_the_hash_check(tmp_path):
    _bucket_export(tmp_path)
    (tmp_path / "fp32" / "p64" / "fusion_decoder.onnx").write_bytes(b"tampered")
    with pytest.raises(ManifestError, match="SHA-256"):
        Manifest.load(tmp_path).verify_files()


def test_a_radar_bucket_without_both_graphs_is_refused(tmp_path):
    _bucket_export(tmp_path)
    data = json.loads((tmp_path / MANIFEST_NAME).read_text())
    del data["precisions"]["fp32"]["radar_buckets"]["64"]["radar_encoder"]
    (tmp_path / MANIFEST_NAME).write_text(json.dumps(data))
    with pytest.raises(ManifestError, match="radar_buckets.64"):
        Manifest.load(tmp_path)
