"""Benchmarks behind `bottlefarm bench`: the MJX env against bare `mjx.step` (`env`), the PPO farm
against stable-baselines3 (`farm`), the CPU quickstart from empty caches (`quickstart`). Each
writes one JSON (default `results/bench/env.json`, `farm.json` or `quickstart_cpu.json`);
`scripts/gpu/run.sh` runs the rows of docs/benchmarks.md into JSONs named by row and card
(`results/bench/farm_paper_h100.json`)."""
