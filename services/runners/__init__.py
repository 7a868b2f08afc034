"""What runs a training job: in one process (`inline`), as supervised services (`launch`),
the router and access commands, the launch preflight, and offline `evaluate`."""
