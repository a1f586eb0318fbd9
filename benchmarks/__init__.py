"""The latency-breakdown benchmark (`sparc-bench`, cli.py) and its tools: FLOP counter (flops.py), matmul
peak (peak.py), per-configuration worker processes (worker.py) and committed results (results/)."""
