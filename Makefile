# The four commands of README.md. Each one runs `setup` first, which is idempotent and fast
# once the workspace is set up.
.PHONY: setup demo test reproduce fuzz

setup:
	@bash scripts/setup.sh

demo: setup
	@bash -c 'source scripts/env.sh && python -m tdcr_bringup.demo $(ARGS)'

test: setup
	@bash scripts/test.sh $(ARGS)

# The whole pipeline into runs/<preset>; its reports/README.md gives the wall time of every step.
# ARGS="--publish" copies the model and reports over the shipped ones.
reproduce: setup
	@bash -c 'source scripts/env.sh && python -m tdcr_training.reproduce $(ARGS)'

# Development: the property tests with new random examples, ROUNDS times (CI runs them derandomized).
fuzz: setup
	@bash scripts/fuzz.sh $(ROUNDS) $(ARGS)
