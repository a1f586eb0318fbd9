"""torch -> ONNX export of SpaRC (`sparc-export`): three graphs per precision, validated, plus a manifest.

- graphs.py: one stage module -> one checked ONNX graph named and typed as in sparc.spec
- ops.py: the `sparc` ONNX domain (KNN, ColumnTopK, TopKGather) with model-local standard fallbacks
- precision.py / fp16.py: the FP16 pass and the measured choice of nodes that stay FP32
- frames.py / validate.py: validation inputs from a recording, torch vs ONNX Runtime over frames
- pipeline.py / cli.py: the all-or-nothing export and its command line (a summary per precision on the
  console, every validation row in EXPORT_DIR/validation.txt and with --verbose)
- errors.py: ExportError, the package's base error (under sparc.errors.SparcError)
"""
