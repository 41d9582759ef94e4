"""Benchmarks: throughput of the canvas, SAC, the physics and the deployment (`make bench`)."""
