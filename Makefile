# mogras: the two commands are `make demo` and `make test`.
# Builds use the `fast` profile (optimised, incremental) and a target folder outside the
# clone, so that repeated runs reuse the dependency build.

CARGO_TARGET_DIR ?= /var/tmp/mogras-target
export CARGO_TARGET_DIR
CARGO   ?= cargo
PROFILE := fast
BIN     := $(CARGO_TARGET_DIR)/$(PROFILE)/mogras
VENV    := .venv
PY      := $(VENV)/bin/python
SHARED_MESHES ?= $(abspath ../shared/data/meshes)
SHARED_OBJECTS ?= $(abspath ../shared/data/objects)

.PHONY: all build lint test slurm-tools demo ycb report report-assets report-screenshot browser engine-demo bench-engine bench-scale bench-decimate bench-interaction bench-geom bench-body bench-scene bench-pipeline schemas tools clean help

all: build

help:
	@echo "make demo            run the pipeline on the synthetic world into out/demo"
	@echo "make test            install the test tools (local venv, local npm folder), check format and lints, run every test"
	@echo "make ycb             the demo pipeline with the five YCB scans of ../shared/data/objects into out/ycb"
	@echo "make lint            cargo fmt --check and clippy -D warnings"
	@echo "make report          mogras report of out/demo into out/demo/report (open out/demo/report/index.html)"
	@echo "make bench-engine    engine overhead, no-op re-run share, --jobs speed-up"
	@echo "make bench-scale     100k-task DAG: planning, no-op rerun, peak memory, overhead per task"
	@echo "make bench-decimate  FA-QEM vs plain QEM vs meshoptimizer (writes docs/decimation.*), then bench-interaction"
	@echo "make bench-interaction  interaction-weighted vs unweighted collision copies on the demo scenes (docs/decimation.md)"
	@echo "make bench-geom      PLY loading, occupancy, distance queries"
	@echo "make bench-body      SMPL-X forward speed"
	@echo "make bench-scene     per-item stage times on one core, grasp quality and time (demo world)"
	@echo "make bench-pipeline  accepted sequences per core-second, projection to MOGRAS scale"

build: report-assets
	$(CARGO) build --profile $(PROFILE) --bin mogras

# Python packages for the tests (pyarrow, DuckDB, numpy, ...) in a local virtual environment.
$(VENV)/.installed: tools/requirements.txt
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r tools/requirements.txt
	touch $@

# The Khronos glTF-Validator, from npm, into a local folder.
tools/gltf/node_modules/.installed: tools/gltf/package.json tools/gltf/package-lock.json
	cd tools/gltf && npm ci --no-audit --no-fund --silent
	touch $@

GLTF_DEPS := $(if $(wildcard tools/gltf/package.json),tools/gltf/node_modules/.installed,)

# The report's page scripts: three.js, marked and the page's code, bundled by esbuild into one
# classic script (tools/report/dist), which `mogras report` copies into every report.
tools/report/node_modules/.installed: tools/report/package.json tools/report/package-lock.json
	cd tools/report && npm ci --no-audit --no-fund --silent
	touch $@

REPORT_SRC := $(wildcard tools/report/src/*)
tools/report/dist/report.js: tools/report/node_modules/.installed $(REPORT_SRC)
	cd tools/report && npm run --silent build

report-assets: tools/report/dist/report.js

# Debian's chromium for the report's browser test (tests/report.rs), installed when missing.
browser:
	@test -x /usr/bin/chromium || { command -v apt-get >/dev/null && apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium; } || echo "chromium is not installed and apt-get could not install it: the report's browser test will fail under MOGRAS_REQUIRE_TOOLS=1"

# SLURM (munged, slurmctld, slurmd, the clients) for tests/slurm.rs, which runs a one-node
# controller in a temporary folder: Debian's slurm-wlm, installed with apt-get when missing.
# Without root or apt-get this says so; the test then fails under MOGRAS_REQUIRE_TOOLS=1.
SLURM_BINS := /usr/sbin/munged /usr/sbin/slurmctld /usr/sbin/slurmd /usr/bin/sbatch
slurm-tools:
	@for b in $(SLURM_BINS); do test -x $$b || missing=1; done; \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends slurm-wlm; \
	  else echo "slurm-wlm is missing and cannot be installed here (needs root and apt-get)"; fi; \
	fi

tools: $(VENV)/.installed $(GLTF_DEPS) report-assets browser slurm-tools

# ORT_DYLIB_PATH: the ONNX Runtime library of the onnxruntime wheel in the venv (the infill
# stage's onnx backend loads it at run time).
ORT_DYLIB = $(shell $(PY) -c 'import glob, os, onnxruntime; print(sorted(glob.glob(os.path.join(os.path.dirname(onnxruntime.__file__), "capi", "libonnxruntime.so*")))[-1])' 2>/dev/null)

# Format and lints first: `cargo fmt --check` (rustfmt.toml) and clippy with warnings as errors
# (the allowed lints are listed, with their reasons, under [workspace.lints] in Cargo.toml).
lint:
	$(CARGO) fmt --all --check
	$(CARGO) clippy --profile $(PROFILE) --workspace --all-targets -- -D warnings

test: tools lint
	ORT_DYLIB_PATH=$(ORT_DYLIB) \
	MOGRAS_PYTHON=$(abspath $(PY)) \
	MOGRAS_GLTF_VALIDATOR=$(abspath tools/gltf/validate.mjs) \
	MOGRAS_SHARED_MESHES=$(SHARED_MESHES) \
	MOGRAS_SHARED_OBJECTS=$(SHARED_OBJECTS) \
	MOGRAS_REPORT_ASSETS=$(abspath tools/report/dist) \
	MOGRAS_REPORT_CHECK=$(abspath tools/report/check.mjs) \
	MOGRAS_CHROMIUM=/usr/bin/chromium \
	MOGRAS_REQUIRE_TOOLS=1 \
	$(CARGO) test --profile $(PROFILE) --workspace --no-fail-fast

# The MOGRAS pipeline on the synthetic world (synthesised into data/synth when absent).
demo: build
	@test -f data/synth/manifest.json || $(BIN) synth --out data/synth
	$(BIN) run configs/demo.toml --out out/demo
	@sed -n '/^## Size/,/^## Stages/p' out/demo/dataset/README.md | sed '$$d'
	@echo "dataset: out/demo/dataset (card: out/demo/dataset/README.md)"

# The demo pipeline with real scanned objects (configs/ycb.toml; SHARED_OBJECTS names their folder).
ycb: build $(VENV)/.installed
	@test -f data/synth/manifest.json || $(BIN) synth --out data/synth
	@test -d $(SHARED_OBJECTS) || { echo "no objects in $(SHARED_OBJECTS) (set SHARED_OBJECTS)"; exit 2; }
	$(BIN) run configs/ycb.toml --set inputs.objects=$(SHARED_OBJECTS) --out out/ycb
	@sed -n '/^## Size/,/^## Stages/p' out/ycb/dataset/README.md | sed '$$d'
	@$(PY) tools/grasp_stats.py out/ycb | sed -n '/^coverage/,$$p'

# The report of the demo run (open out/demo/report/index.html in a browser).
report: build
	@test -f out/demo/status.json || $(MAKE) demo
	$(BIN) report out/demo --out out/demo/report

# The README's screenshot of the report, taken by the browser test's script.
report-screenshot: report browser
	node tools/report/check.mjs out/demo/report out/demo/status.json --screenshot docs/report.png

# The engine's test-stage pipeline.
engine-demo: build
	$(BIN) run configs/engine-demo.toml --out out/engine-demo
	@cat out/engine-demo/summary/summary.txt

bench-engine:
	$(CARGO) run --profile $(PROFILE) --example bench_engine

# The engine at scale: 100,001 test-stage tasks (planning, full run, no-op rerun, peak memory).
bench-scale:
	$(CARGO) run --profile $(PROFILE) --example bench_scale

# MeshLab's quadric edge collapse (pymeshlab) for the decimation benchmark, in a venv of its own
# so that it cannot move the test venv's packages; without it (offline) the MeshLab rows are
# skipped. BENCH_MESHLAB_PYTHON names another Python with pymeshlab.
MESHLAB_VENV := .venv-meshlab
$(MESHLAB_VENV)/.installed:
	python3 -m venv $(MESHLAB_VENV) && $(MESHLAB_VENV)/bin/python -m pip install --quiet --disable-pip-version-check pymeshlab numpy && touch $@ \
		|| echo "pymeshlab could not be installed into $(MESHLAB_VENV): bench-decimate runs without the MeshLab rows"

bench-decimate: $(MESHLAB_VENV)/.installed
	MOGRAS_SHARED_MESHES=$(SHARED_MESHES) BENCH_MESHLAB_PYTHON=$${BENCH_MESHLAB_PYTHON:-$(CURDIR)/$(MESHLAB_VENV)/bin/python} \
		$(CARGO) run --profile $(PROFILE) -p mogras-decimate --example bench_decimate
	$(MAKE) bench-interaction

# Writes its section of docs/decimation.md (between the interaction markers), so it runs
# after bench-decimate, which rewrites the rest.
bench-interaction:
	$(CARGO) run --profile $(PROFILE) -p mogras-scene --example bench_interaction

bench-geom:
	$(CARGO) run --profile $(PROFILE) -p mogras-geom --bin geom-bench

bench-body:
	$(CARGO) run --profile $(PROFILE) -p mogras-body --example bench_body

# Per-item stage costs on the synthetic world, one core (scene_prep, floor_refine, placement, walk_align).
bench-scene: build $(VENV)/.installed
	@test -f data/synth/manifest.json || $(BIN) synth --out data/synth
	rm -rf out/bench-scene
	$(BIN) run configs/demo.toml --out out/bench-scene --jobs 1 -q
	$(PY) tools/stage_times.py out/bench-scene scenes floors placements walks grasps infill filter
	$(PY) tools/grasp_stats.py out/bench-scene

# Throughput of the whole pipeline on the `mogras` preset of the synthetic world, both cores.
bench-pipeline: build $(VENV)/.installed
	@test -f data/synth-mogras/manifest.json || $(BIN) synth --preset mogras --out data/synth-mogras
	sed 's#../data/synth#../data/synth-mogras#' configs/demo.toml > configs/.bench-pipeline.toml
	rm -rf out/bench-pipeline
	$(PY) tools/bench_pipeline.py $(BIN) configs/.bench-pipeline.toml out/bench-pipeline 2

# Rewrites schemas/ from the schemas defined in code (a test checks they agree).
schemas: build
	$(BIN) schemas --out schemas

clean:
	rm -rf out $(VENV) $(MESHLAB_VENV) tools/gltf/node_modules tools/report/node_modules tools/report/dist
