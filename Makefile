# The README's two commands are `make run` and `make test`; both pull in `make deps`.
CASE ?= cases/mishra2016.toml
RUN ?= runs/mishra2016
VENV ?= .venv
PY := $(VENV)/bin/python
APT_PKGS := liggghts libliggghts3 openfoam gmsh openmpi-bin
STAMP := $(VENV)/.deps-stamp

.PHONY: deps case run figures ensemble sensitivity speed test bench lint clean

deps: $(STAMP)

$(STAMP): pyproject.toml
	@missing=""; for p in $(APT_PKGS); do \
		dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q "install ok installed" || missing="$$missing $$p"; \
	done; \
	if [ -n "$$missing" ]; then \
		echo "installing Debian packages:$$missing"; \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null; \
	fi
	@test -x $(PY) || python3 -m venv $(VENV)
	@$(PY) -m pip install -q --disable-pip-version-check -e '.[test]' >$(VENV)/pip.log 2>&1 || { cat $(VENV)/pip.log; exit 1; }
	@touch $(STAMP)

case: deps
	$(VENV)/bin/coupler case $(CASE) -o $(RUN)

run: case
	$(VENV)/bin/coupler run $(RUN)

# The README's figure, redrawn from the default run (reruns only what is not up to date).
figures: run
	cp $(RUN)/post/width_paper.png docs/figures/width.png

# The seed noise of the default case, then the modelling choices ranked against it
# (docs/BENCHMARKS.md, "Which choices move the answer"); finished runs are reused.
ensemble: run
	$(VENV)/bin/coupler ensemble $(RUN) --seeds 8 --jobs 2

sensitivity: ensemble
	$(VENV)/bin/coupler study $(RUN) --sensitivity --jobs 2

# The cheaper settings that change the answer, ranked against the same noise
# (docs/BENCHMARKS.md, "What a faster answer costs").
speed: ensemble
	$(VENV)/bin/coupler study $(RUN) --speed --jobs 2

test: deps
	$(VENV)/bin/python -m pytest -q tests

bench: deps
	$(VENV)/bin/python -m coupler.bench

lint: deps
	$(VENV)/bin/ruff check coupler post tests

clean:
	rm -rf runs
