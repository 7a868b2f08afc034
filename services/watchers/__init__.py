"""What a run shows while it trains: one aggregated view (`model`) fed from Zenoh or MCAP
(`sources`), drawn by the web dashboard, the terminal `watch` and the `plot` command."""
