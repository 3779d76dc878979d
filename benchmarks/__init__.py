"""Performance measurements (not tests): `python -m benchmarks [--quick] [--json FILE]`."""
