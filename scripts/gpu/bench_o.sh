# GPU call O (one H100, about 3 minutes): issue 7's GPU quickstart, its training half. The GPU
# machine lacks the pipeline's packages (no registry, 64 MiB of wheels a call), so it trains the
# DR study as `bottlefarm quickstart` would there (`configs/paper.yaml`, with result writes) and
# sends the sweep back as one archive in 15 MB parts (a call returns files of at most 16 MiB;
# the sweep packs to 28 MB); here: `cat paper.tgz.part-* | tar -xz -C results` and
# `bottlefarm quickstart --sweep results/paper --pipeline-runs 10 --gap-runs 10`.
source scripts/gpu/setup.sh || exit 1
mkdir -p results
( time BOTTLEFARM_JAX_CACHE=$PWD/.cache/o timeout 300 python3 -m bottlefarm.cli train \
    --config configs/paper.yaml --out results/paper --no-progress ) 2>&1 | nowarp | tail -5
tar -cz -C results paper | split -b 15000000 - $OUT/paper.tgz.part- && ls -la $OUT
