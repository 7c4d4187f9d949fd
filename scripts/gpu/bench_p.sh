# GPU call P (one H100, about 5 minutes): call O again (session 8's O trained but its one
# 28 MB archive did not come back), the no-DR study (paper_no_dr.yaml, the paper's exact
# setting) trained the same way for Fig. 10's DR-vs-no-DR overlay (sent back as
# paper_no_dr.tgz.part-*; here `cat paper_no_dr.tgz.part-* | tar -xz -C results`), then the
# dynamic `unscrew` study cold at the DR study's physics, 12 x 1/120 s per control step instead
# of 25 x 4 ms: how far the 30 s target is with arm dynamics (a data point; the config keeps
# 25 x 4 ms, see its header).
source scripts/gpu/setup.sh || exit 1
bash scripts/gpu/bench_o.sh | tail -8
( time BOTTLEFARM_JAX_CACHE=$PWD/.cache/p timeout 150 python3 -m bottlefarm.cli train \
    --config configs/paper_no_dr.yaml --out results/paper_no_dr --no-progress ) 2>&1 | nowarp | tail -4
tar -cz -C results paper_no_dr | split -b 15000000 - $OUT/paper_no_dr.tgz.part-
BOTTLEFARM_JAX_CACHE=$PWD/.cache/p2 farm 100 paper_no_dr farm_no_dr_120hz_cold --no-sb3 \
  --set env_overrides.timestep_s=0.0083333333 --set env_overrides.n_substeps=12
ls -la $OUT
