"""Benchmarks behind `bottlefarm bench`: the MJX env against bare `mjx.step` (`env`), the PPO farm
against stable-baselines3 (`farm`). Each writes one JSON under `results/bench/`."""
