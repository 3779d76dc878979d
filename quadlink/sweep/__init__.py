"""Monte Carlo robustness sweeps: spec, sampling, runner, storage, summary, plots."""
