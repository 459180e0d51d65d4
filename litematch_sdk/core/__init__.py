"""The foundation every layer may import: the model configuration, optional-dependency gates, warnings
at the caller, the precision vocabulary, hardware facts and the ONNX metadata schema (standard library
and numpy only)."""
