"""Batches of runs: `compare` (policies side by side), `sweep` (generated teams), `bench`
(benchmarks that print JSON). Each runs things, then hands the traces to `analysis`."""
