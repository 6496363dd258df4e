# The two commands of the README. Both set everything up first (scripts/setup.sh is idempotent).
.PHONY: setup demo test lint bench

setup:
	./scripts/setup.sh

demo: setup
	.venv/bin/smolmem demo

test: setup
	.venv/bin/python -m pytest -q

lint: setup
	.venv/bin/ruff check smolmem tests benchmarks

bench: setup
	.venv/bin/python benchmarks/twin_throughput.py
	.venv/bin/python benchmarks/expert_success.py
