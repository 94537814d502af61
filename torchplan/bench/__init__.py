"""Benchmarks behind ``torchplan bench NAME``; each module has ``main(argv, prog) -> int``."""
