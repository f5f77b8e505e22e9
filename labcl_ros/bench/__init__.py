"""Measurement for `labcl_bench`: stage timings, FLOPs, the machine's matmul rate, and the
plain per-pair Python DMPR-PS rules that the vectorised ones are compared against."""
