#!/usr/bin/env bash
# The project's test command (what the README and CI run): the default, CPU-only suite.
set -uo pipefail
# XLA's CPU scheduler flag: see mjx_env/xla.py (vmapped MJX steps can deadlock without it).
# LLVM at -O1, as the farm compiles for a CPU (`train.farm.HOST_COMPILER_OPTIONS`): shorter
# compiles, and the tests' verdicts hold at every optimization level.
export XLA_FLAGS="${XLA_FLAGS:---xla_cpu_enable_concurrency_optimized_scheduler=false --xla_backend_optimization_level=1}"
# Two pytest-xdist workers (BOTTLEFARM_TEST_WORKERS=0 runs in one process); the tests of one
# compiled env share a worker (tests/conftest.py), so it compiles once.
workers="${BOTTLEFARM_TEST_WORKERS:-2}"
python -m pytest -q -n "$workers" --dist loadgroup "$@"
rc=$?
if [ $rc -eq 5 ]; then
  echo "pytest collected no tests: failing" >&2
  exit 1
fi
exit $rc
