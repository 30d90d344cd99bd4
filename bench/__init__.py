"""Benchmarks (`make bench`): each bench_<topic>.py has run() -> dict; results go to bench/results/."""
