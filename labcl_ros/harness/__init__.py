"""What the command modules in `labcl_ros.tools` run beyond detection and training: the benchmark
measurements of `labcl_bench` (stage timings, FLOPs, the machine's matmul rate, forward options,
random-weight models of a given architecture, the training step against its fp32 reference with
the plain reference losses and colour jitter, the plain per-pair Python DMPR-PS rules the
vectorised ones are compared against), the real node as a process (`node_process`) with the
stress runs, the demo and the end-to-end node latency built on it, and the in-process measurement
of what the node adds (`latency`)."""
