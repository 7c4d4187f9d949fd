# GPU call P (one H100, about 4 minutes): call O again (session 8's O trained but its one
# 28 MB archive did not come back), then the dynamic `unscrew` study (paper_no_dr.yaml) cold
# at the DR study's physics, 12 x 1/120 s per control step instead of 25 x 4 ms: how far the
# 30 s target is with arm dynamics (a data point; the config keeps 25 x 4 ms, see its header).
source scripts/gpu/setup.sh || exit 1
bash scripts/gpu/bench_o.sh | tail -8
BOTTLEFARM_JAX_CACHE=$PWD/.cache/p farm 120 paper_no_dr farm_no_dr_120hz_cold --no-sb3 \
  --set env_overrides.timestep_s=0.0083333333 --set env_overrides.n_substeps=12
ls -la $OUT
