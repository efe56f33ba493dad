.PHONY: setup run test
setup:
	bash scripts/setup.sh

# Start the service with demo data (SQLite + embedded worker).
run: setup
	bash scripts/run.sh

# Lint, type-check and run the whole test suite.
test: setup
	bash scripts/test.sh
