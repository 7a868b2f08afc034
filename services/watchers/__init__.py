"""What a run shows while it trains: its stats stream decoded once (`decode`) into one
aggregated view (`model`) fed from Zenoh or MCAP (`sources`), drawn in the terminal
(`console`: the launcher's table, `status`, `watch`), by the web dashboard and the `plot`
command, and written as TensorBoard event files (`tensorboard`)."""
