"""Exporting LiteMatch to ONNX: `export` (trace, verify, write one graph) and `cache` (the verified
graphs of trained weights under ``<home>/onnx`` and how long an export takes). Below `weights`
(which exports a manifest entry's graph) and the runtime that opens the graphs."""
