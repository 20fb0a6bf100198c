"""Studies on the twin: batched runs, the dither tuning, robustness, sweeps and the regression
runs."""
