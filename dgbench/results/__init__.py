"""Results: the trial and iteration files (store), their statistics and the leaderboard (score,
plot), comparisons of runs (diff), traces and the sweeps' figures: all from parquet, never the simulator."""
