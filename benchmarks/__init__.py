"""Performance harnesses (not tests): throughput and latency, printed as ratios."""
