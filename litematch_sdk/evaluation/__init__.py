"""Measuring: metrics, the SGBM baseline, the evaluation loop and the latency benchmark."""
