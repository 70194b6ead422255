"""Benchmarks as importable functions: runtime and throughput of the pipeline (`cbev.bench.runtime`)."""
